//! Subcommands, one module each.

pub mod config;
pub mod fuse;
pub mod merge;
pub mod pdr;
pub mod plot;
pub mod run;
pub mod sense;
pub mod slurm;
pub mod study;
pub mod sweep;
pub mod world;
