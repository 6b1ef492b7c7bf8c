//! The `launcher` library behind the `v2xfuse` command: the configuration
//! schema, the campaign and the study, the multi-process run, the outputs
//! (summary, tables, figures), sharding and cluster runs, and one module
//! per subcommand (`cmd`). The `v2xfuse` binary (`main.rs`) only parses
//! the command line and calls [`cmd`]; benchmarks and tests call the same
//! code directly (e.g. [`config::Config::load`], [`study`],
//! [`summary::Summary`]).

pub mod campaign;
pub mod cmd;
pub mod config;
pub mod figures;
pub mod fleet;
pub mod hlog;
pub mod merge;
pub mod orchestrate;
pub mod outputs;
pub mod paired;
pub mod pipeline;
pub mod scenario;
pub mod shard;
pub mod slurm;
pub mod study;
pub mod summary;
