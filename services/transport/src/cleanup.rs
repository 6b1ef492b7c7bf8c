//! Cleanup of a run's resources.
//!
//! - A node whose process died without dropping it (killed with -9, a
//!   crash) leaves its files: node details and monitor lock under
//!   `<root>/nodes/`, its ports' data segments and connections in
//!   `/dev/shm`, its services' entries. iceoryx2 sees such a node as *dead*
//!   (its monitor file lock is free) and [`cleanup_dead_nodes`] removes its
//!   resources and deregisters it from its services; a service whose last
//!   node goes away is removed with it. Node creation and service opening do
//!   the same implicitly ([`crate::RunConfig::iceoryx_config`]).
//! - [`remove_run`] at the end of a run: cleans dead nodes, then (when no
//!   node of the run is alive) deletes whatever is left: `/dev/shm` entries
//!   with the run's prefix and the run's root directory.
//! - [`remaining_files`] lists what is left, so tests can check that
//!   nothing remains.

use std::path::PathBuf;
use std::time::Duration;

use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::{CallbackProgression, ipc};

use crate::error::TransportError;
use crate::run::{RunConfig, SHM_DIR};

/// What a cleanup did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose resources were removed.
    pub dead_nodes_removed: u64,
    /// Dead nodes that could not be removed (permissions, or another
    /// process cleaning them for longer than the timeout).
    pub dead_nodes_failed: u64,
    /// Nodes of the run still alive.
    pub alive_nodes: u64,
    /// Nodes in an inaccessible or undefined state.
    pub other_nodes: u64,
    /// Files deleted by [`remove_run`] after the node cleanup.
    pub files_removed: u64,
    /// The first dead-node cleanup failure, if any.
    pub first_failure: Option<String>,
}

/// Removes the resources of every dead node of `run` (processes that ended
/// without dropping their nodes, e.g. killed with -9; reap them first: a
/// zombie may still hold its node's lock). Safe while other nodes of the
/// run are alive.
pub fn cleanup_dead_nodes(run: &RunConfig) -> Result<CleanupReport, TransportError> {
    let config = run.iceoryx_config()?;
    let mut report = CleanupReport::default();
    if !run.root.exists() {
        return Ok(report);
    }
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => report.alive_nodes += 1,
            NodeState::Dead(view) => {
                let id = format!("{:?}", view.id());
                match view.blocking_remove_stale_resources(Duration::from_secs(2)) {
                    Ok(()) => report.dead_nodes_removed += 1,
                    Err(e) => {
                        report.dead_nodes_failed += 1;
                        report
                            .first_failure
                            .get_or_insert(format!("dead node {id}: {e:?}"));
                    }
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.other_nodes += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Cleanup {
        prefix: run.prefix.clone(),
        detail: format!("listing nodes: {e:?}"),
    })?;
    Ok(report)
}

/// Every file of `run` still present: `/dev/shm` entries starting with the
/// prefix and every file below the run's root directory, sorted.
pub fn remaining_files(run: &RunConfig) -> Result<Vec<PathBuf>, TransportError> {
    let io = |what: &str, e: std::io::Error| TransportError::Cleanup {
        prefix: run.prefix.clone(),
        detail: format!("{what}: {e}"),
    };
    let mut out = Vec::new();
    match std::fs::read_dir(SHM_DIR) {
        Ok(entries) => {
            for entry in entries {
                let entry = entry.map_err(|e| io("reading /dev/shm", e))?;
                if entry.file_name().to_string_lossy().starts_with(&run.prefix) {
                    out.push(entry.path());
                }
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(io("reading /dev/shm", e)),
    }
    let mut stack = vec![run.root.clone()];
    while let Some(dir) = stack.pop() {
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(io(&format!("reading {}", dir.display()), e)),
        };
        for entry in entries {
            let entry = entry.map_err(|e| io(&format!("reading {}", dir.display()), e))?;
            let kind = entry.file_type().map_err(|e| io("file type", e))?;
            if kind.is_dir() {
                stack.push(entry.path());
            } else {
                out.push(entry.path());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Ends a run: [`cleanup_dead_nodes`], then deletes the run's remaining
/// `/dev/shm` entries and its root directory. Fails without deleting
/// anything if a node of the run is still alive (stop and reap every
/// process of the run, and drop this process's endpoints, first).
pub fn remove_run(run: &RunConfig) -> Result<CleanupReport, TransportError> {
    let mut report = cleanup_dead_nodes(run)?;
    if report.alive_nodes > 0 {
        return Err(TransportError::Cleanup {
            prefix: run.prefix.clone(),
            detail: format!(
                "{} node(s) of the run are still alive; stop them before removing the run",
                report.alive_nodes
            ),
        });
    }
    for path in remaining_files(run)? {
        if path.starts_with(SHM_DIR) {
            match std::fs::remove_file(&path) {
                Ok(()) => report.files_removed += 1,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    return Err(TransportError::Cleanup {
                        prefix: run.prefix.clone(),
                        detail: format!("removing {}: {e}", path.display()),
                    });
                }
            }
        } else {
            report.files_removed += 1;
        }
    }
    match std::fs::remove_dir_all(&run.root) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => {
            return Err(TransportError::Cleanup {
                prefix: run.prefix.clone(),
                detail: format!("removing {}: {e}", run.root.display()),
            });
        }
    }
    Ok(report)
}

/// What [`cleanup_stale_runs`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StaleReport {
    /// Prefixes of dead earlier runs whose files were removed.
    pub removed: Vec<String>,
    /// Runs left alone because a node of theirs is alive (or could not be
    /// examined).
    pub skipped: u64,
}

/// Files of runs younger than this with no node yet are left alone: they
/// may be starting (the root directory exists before the first node).
const STALE_MIN_AGE: Duration = Duration::from_secs(30);

/// Removes the files of dead earlier runs whose prefix starts with
/// `prefix_start` (e.g. `v2x_run_`, the launcher's runs): every root
/// directory under `base` of such a run whose nodes are all dead (killed
/// with -9, or a launcher killed with -9 whose stages then stopped) is
/// removed with [`remove_run`], and so are `/dev/shm` entries of such runs
/// whose root directory is gone (older than 30 s). A run with a live node
/// is never touched; a run without any node is removed only when its root
/// directory is older than 30 s.
pub fn cleanup_stale_runs(base: &std::path::Path, prefix_start: &str) -> StaleReport {
    let mut report = StaleReport::default();
    let old = |p: &std::path::Path| {
        std::fs::metadata(p)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age >= STALE_MIN_AGE)
    };
    let mut roots = std::collections::BTreeSet::new();
    if let Ok(entries) = std::fs::read_dir(base) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with(prefix_start) || !e.path().is_dir() {
                continue;
            }
            roots.insert(name.clone());
            // Unique prefixes end in `_`, their root directory does not.
            let run = RunConfig {
                prefix: format!("{name}_"),
                root: e.path(),
            };
            if run.validate().is_err() {
                report.skipped += 1;
                continue;
            }
            match cleanup_dead_nodes(&run) {
                Ok(r) if r.alive_nodes == 0 && r.other_nodes == 0 && r.dead_nodes_failed == 0 => {
                    if (r.dead_nodes_removed == 0 && !old(&run.root)) || remove_run(&run).is_err() {
                        report.skipped += 1;
                    } else {
                        report.removed.push(run.prefix);
                    }
                }
                _ => report.skipped += 1,
            }
        }
    }
    // Shared memory of runs whose root directory is already gone.
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(rest) = name.strip_prefix(prefix_start) else {
                continue;
            };
            // `<prefix_start><unique>_<iceoryx2 name>`: the run's root is
            // `<prefix_start><unique>`.
            let Some((unique, _)) = rest.split_once('_') else {
                continue;
            };
            let root_name = format!("{prefix_start}{unique}");
            if roots.contains(&root_name) || base.join(&root_name).exists() || !old(&e.path()) {
                continue;
            }
            if std::fs::remove_file(e.path()).is_ok() {
                let p = format!("{root_name}_");
                if !report.removed.contains(&p) {
                    report.removed.push(p);
                }
            }
        }
    }
    report
}
