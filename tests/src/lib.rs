//! Helpers for the end-to-end tests in `tests/tests/`: locating the
//! workspace's binaries, temporary directories, unique names, and child
//! processes that are always ended (killed and reaped) when a test ends,
//! even when it fails.

use std::path::PathBuf;
use std::process::{Child, Command, Output};

/// Path of a workspace binary built by the same `cargo test` invocation
/// (`target/<profile>/<name>`). Every binary the tests use belongs to a
/// package with an integration test, so cargo builds it before any test
/// runs.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test-binary>
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let p = profile_dir.join(name);
    assert!(
        p.exists(),
        "{} not found: build the workspace first (cargo test --workspace builds it)",
        p.display()
    );
    p
}

/// Runs `v2xfuse` with `args` to completion.
pub fn v2xfuse(args: &[&str]) -> Output {
    Command::new(bin("v2xfuse"))
        .args(args)
        .output()
        .expect("spawning v2xfuse")
}

/// Like [`v2xfuse`] but panics with stderr unless it succeeded.
pub fn v2xfuse_ok(args: &[&str]) -> Output {
    let out = v2xfuse(args);
    assert!(
        out.status.success(),
        "v2xfuse {args:?} failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A child process that is killed and reaped when dropped.
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    /// Wraps `child`.
    pub fn new(child: Child) -> Self {
        ChildGuard(Some(child))
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A name unique to this test process and call (for iceoryx2 prefixes).
pub fn unique(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{tag}{}x{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Reads and parses a JSON file.
pub fn read_json(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The contract every stage process keeps on its command line (used by each
/// stage package's `tests/cli.rs`, which also makes `cargo test --workspace`
/// build the binary): `--help` works and names `--config` and `--clock`, and
/// a missing config file is an error naming the file.
pub fn check_stage_cli(exe: &str) {
    let name = std::path::Path::new(exe)
        .file_name()
        .map(|n| n.to_string_lossy().to_string());
    let name = name.unwrap_or_default();
    let out = Command::new(exe)
        .arg("--help")
        .output()
        .unwrap_or_else(|e| panic!("running {name}: {e}"));
    assert!(out.status.success(), "{name} --help failed");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("--config") && text.contains("--clock"),
        "{name}: {text}"
    );

    let out = Command::new(exe)
        .args([
            "--config",
            "/nonexistent/c.toml",
            "--out",
            "/tmp",
            "--prefix",
            "v2x_cli_x_",
        ])
        .output()
        .unwrap_or_else(|e| panic!("running {name}: {e}"));
    assert!(!out.status.success(), "{name} accepted a missing config");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("c.toml"),
        "{name}: error does not name the file"
    );
}

/// Pids of live processes whose command line mentions `prefix` (the stage
/// processes get `--prefix <prefix>`).
pub fn processes_with(prefix: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        // Zombies have an empty command line; a live stage has its args.
        if String::from_utf8_lossy(&cmd).contains(prefix) {
            pids.push(pid);
        }
    }
    pids
}

/// The pid of a live child of `parent` whose executable name is `name`.
pub fn child_named(parent: u32, name: &str) -> Option<u32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // "pid (comm) state ppid ..."; comm may hold spaces, so split after ')'.
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let comm = &stat[open + 1..close];
        let mut rest = stat[close + 1..].split_whitespace();
        let (_state, ppid) = (rest.next(), rest.next().and_then(|p| p.parse::<u32>().ok()));
        // comm is cut at 15 bytes. Exact match: a child between fork and
        // exec still carries the parent's comm ("v2xfuse"), a prefix of
        // every stage name.
        if ppid == Some(parent) && comm == &name[..name.len().min(15)] {
            return Some(pid);
        }
    }
    None
}
