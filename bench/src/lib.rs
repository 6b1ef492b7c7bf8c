//! Benchmarks of v2xfuse. The binaries in `src/bin` each print their
//! figures; the default binary (`src/main.rs`, `cargo run --release -p
//! bench -- all`) is the report of issue 16: the transport floor
//! ([`floor`]), the pipeline through the launcher ([`pipeline`]), the fusion
//! step on the ego frame ([`fusion_frame`]) and the targets ([`report`]).

pub mod floor;
pub mod fusion_frame;
pub mod iox;
pub mod payload;
pub mod pipeline;
pub mod report;
pub mod uds;
