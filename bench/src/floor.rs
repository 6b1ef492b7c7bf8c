//! The transport floor with the project's real messages: a ping-pong
//! between this process and a peer *process* (the bench binary re-executed
//! with the hidden role `__peer`) over iceoryx2 (event wake-up or
//! busy-wait) and over a Unix domain socket, and between two threads over
//! crossbeam; back to back and at a 10 Hz cadence.
//!
//! Each round: the ping side fills the message for the round (in place in
//! an iceoryx2 loan, or in a reused buffer), the transport stamps its
//! publish time, the echo receives and validates it and sends it back
//! (iceoryx2: the used bytes copied into a fresh loan; socket: the used
//! bytes written back; crossbeam: the `Box` moved back), stamped again, and
//! the ping side receives and validates the echo. Recorded per round:
//! - `rtt`: ping's clock before the fill to after the echo's validation;
//! - `hop`: one-way, the echo's publish stamp to the ping's receive
//!   (both `CLOCK_MONOTONIC`, `transport::now_ns`, across the processes),
//!   the runtime's definition of a hop (consumer receive minus producer
//!   publish), taken before validation.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use ipc_types::Validate;
use transport::{RunConfig, now_ns, remove_run};

use crate::iox::{self, Wake};
use crate::payload::{Kind, PING_STAGE, PONG_STAGE, Payload};
use crate::uds;
use crate::with_payload;

/// A transport variant of the floor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// iceoryx2 through the `transport` crate, between two processes.
    Iox(Wake),
    /// iceoryx2 between two processes, both sides busy-waiting (back to
    /// back only: at 10 Hz the echo would spin for the whole run).
    IoxSpinBoth,
    /// Length-prefixed `UnixStream`, between two processes.
    Uds,
    /// crossbeam channels between two threads, `Box` moved.
    Crossbeam,
}

impl Variant {
    /// Back-to-back variants, in table order. In `Iox(Wake::Busy)` the
    /// ping side (whose receive ends the recorded hop) polls; the echo
    /// sleeps on the event in both iceoryx2 variants.
    pub const BACK_TO_BACK: [Variant; 5] = [
        Variant::Iox(Wake::Event),
        Variant::Iox(Wake::Busy),
        Variant::IoxSpinBoth,
        Variant::Uds,
        Variant::Crossbeam,
    ];
    /// 10 Hz variants: all but [`Variant::IoxSpinBoth`] (the busy-wait
    /// receiver of `Iox(Wake::Busy)` spins only from its send until the
    /// echo is in).
    pub const CADENCE: [Variant; 4] = [
        Variant::Iox(Wake::Event),
        Variant::Iox(Wake::Busy),
        Variant::Uds,
        Variant::Crossbeam,
    ];

    /// Short name (JSON, log tags).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Iox(Wake::Event) => "iceoryx2-event",
            Variant::Iox(Wake::Busy) => "iceoryx2-busy",
            Variant::IoxSpinBoth => "iceoryx2-busy-both",
            Variant::Uds => "unix-socket",
            Variant::Crossbeam => "crossbeam",
        }
    }

    /// Table label.
    pub fn label(self) -> &'static str {
        match self {
            Variant::Iox(Wake::Event) => "iceoryx2 procs, event wake-up",
            Variant::Iox(Wake::Busy) => "iceoryx2 procs, busy-wait recv",
            Variant::IoxSpinBoth => "iceoryx2 procs, busy-wait both",
            Variant::Uds => "Unix socket procs, blocking",
            Variant::Crossbeam => "crossbeam threads, Box moved",
        }
    }
}

/// Back to back or at 10 Hz.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The next round starts as soon as the previous echo is in.
    BackToBack,
    /// One round per variant every 100 ms (the variants staggered evenly
    /// within the period).
    Cadence10Hz,
}

impl Mode {
    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            Mode::BackToBack => "back-to-back",
            Mode::Cadence10Hz => "10hz",
        }
    }
}

/// One measured (payload, variant, mode).
#[derive(Debug, Clone)]
pub struct Measured {
    /// Payload.
    pub kind: Kind,
    /// Transport.
    pub variant: Variant,
    /// Schedule.
    pub mode: Mode,
    /// Round trips, ns.
    pub rtt: Histogram<u64>,
    /// One-way hops (echo publish to ping receive), ns.
    pub hop: Histogram<u64>,
    /// Rejected, lost or reordered samples at the ping side (0 expected).
    pub faults: u64,
}

/// A fresh histogram: 1 ns to 60 s, 3 significant digits.
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static histogram bounds are valid")
}

/// The ping side of one variant of one payload.
trait Link {
    fn send(&mut self, tick: u64) -> Result<(), String>;
    fn receive(&mut self, tick: u64) -> Result<u64, String>;
    fn faults(&self) -> u64 {
        0
    }
}

struct IoxLink<T: Payload> {
    ping: iox::Ping<T>,
    entries: usize,
}

impl<T: Payload> Link for IoxLink<T> {
    fn send(&mut self, tick: u64) -> Result<(), String> {
        self.ping.send(tick, self.entries)
    }
    fn receive(&mut self, tick: u64) -> Result<u64, String> {
        self.ping.receive(tick)
    }
    fn faults(&self) -> u64 {
        self.ping.faults()
    }
}

struct UdsLink<T: Payload> {
    link: uds::Link<T>,
    entries: usize,
}

impl<T: Payload> Link for UdsLink<T> {
    fn send(&mut self, tick: u64) -> Result<(), String> {
        self.link.send(tick, self.entries)
    }
    fn receive(&mut self, tick: u64) -> Result<u64, String> {
        self.link.receive(tick)
    }
}

struct CrossbeamLink<T: Payload> {
    tx: Option<crossbeam::channel::Sender<Box<T>>>,
    rx: crossbeam::channel::Receiver<Box<T>>,
    buf: Option<Box<T>>,
    entries: usize,
    echo: Option<std::thread::JoinHandle<Result<(), String>>>,
}

impl<T: Payload> CrossbeamLink<T> {
    fn new(entries: usize) -> Self {
        let (tx, ping_rx) = crossbeam::channel::bounded::<Box<T>>(8);
        let (pong_tx, rx) = crossbeam::channel::bounded::<Box<T>>(8);
        let echo = std::thread::spawn(move || -> Result<(), String> {
            while let Ok(mut m) = ping_rx.recv() {
                m.validate().map_err(|e| e.to_string())?;
                m.header_mut().stamp_mut(PONG_STAGE).publish_ns = now_ns();
                if pong_tx.send(m).is_err() {
                    break;
                }
            }
            Ok(())
        });
        CrossbeamLink {
            tx: Some(tx),
            rx,
            buf: Some(bytemuck::zeroed_box()),
            entries,
            echo: Some(echo),
        }
    }
}

impl<T: Payload> Link for CrossbeamLink<T> {
    fn send(&mut self, tick: u64) -> Result<(), String> {
        let mut m = self.buf.take().ok_or("no buffer: echo outstanding")?;
        let n = m.used_len();
        bytemuck::bytes_of_mut(&mut *m)[..n].fill(0);
        m.fill(tick, self.entries);
        m.header_mut().stamp_mut(PING_STAGE).publish_ns = now_ns();
        self.tx
            .as_ref()
            .ok_or("closed")?
            .send(m)
            .map_err(|_| "crossbeam echo thread ended".to_string())
    }
    fn receive(&mut self, tick: u64) -> Result<u64, String> {
        let m = self
            .rx
            .recv_timeout(Duration::from_secs(10))
            .map_err(|e| format!("crossbeam echo: {e}"))?;
        let at = now_ns();
        m.validate().map_err(|e| e.to_string())?;
        let h = m.header();
        if h.tick != tick {
            return Err(format!("echo of tick {} instead of {tick}", h.tick));
        }
        let hop = at.saturating_sub(h.stamp(PONG_STAGE).publish_ns);
        self.buf = Some(m);
        Ok(hop)
    }
}

impl<T: Payload> Drop for CrossbeamLink<T> {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(h) = self.echo.take() {
            match h.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => eprintln!("crossbeam echo failed: {e}"),
                Err(_) => eprintln!("crossbeam echo panicked"),
            }
        }
    }
}

/// The peer process: killed and reaped when dropped unless it has ended
/// (given 2 s to end on its own first).
struct PeerGuard {
    child: Child,
}

impl PeerGuard {
    fn spawn(exe: &Path, specs: &[String], run: Option<&RunConfig>) -> Result<Self, String> {
        let mut cmd = Command::new(exe);
        cmd.arg("__peer")
            .args(specs)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(run) = run {
            for (k, v) in run.env() {
                cmd.env(k, v);
            }
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("starting peer {}: {e}", exe.display()))?;
        let stdout = child.stdout.take().ok_or("peer stdout not piped")?;
        let mut guard = PeerGuard { child };
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .map_err(|e| format!("reading peer: {e}"))?;
        if line.trim() != "ready" {
            let status = guard.child.try_wait().ok().flatten();
            return Err(format!(
                "peer did not start (said {:?}, status {status:?})",
                line.trim()
            ));
        }
        Ok(guard)
    }
}

impl Drop for PeerGuard {
    fn drop(&mut self) {
        let until = Instant::now() + Duration::from_secs(2);
        while Instant::now() < until {
            match self.child.try_wait() {
                Ok(Some(_)) | Err(_) => return,
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The ping ends of a set of variants, their peer and their cleanup.
struct Session {
    links: Vec<Box<dyn Link>>,
    peer: Option<PeerGuard>,
    run: Option<RunConfig>,
}

impl Drop for Session {
    fn drop(&mut self) {
        // Ports first, then the peer (ends after its last echo, or is
        // killed), then the run's files (dead-node cleanup included).
        self.links.clear();
        self.peer = None;
        if let Some(run) = &self.run
            && let Err(e) = remove_run(run)
        {
            eprintln!("removing iceoryx2 run {}: {e}", run.prefix);
        }
    }
}

fn socket_path(i: usize) -> PathBuf {
    std::env::temp_dir().join(format!(
        "v2xbench-{}-{}-{i}.sock",
        std::process::id(),
        now_ns() % 1_000_000_007
    ))
}

/// Opens the ping ends of `pairs` for `total` rounds each, starting one
/// peer process for the iceoryx2 and socket variants.
fn open(peer_exe: &Path, pairs: &[(Kind, Variant)], total: u64) -> Result<Session, String> {
    let needs_iox = pairs
        .iter()
        .any(|(_, v)| matches!(v, Variant::Iox(_) | Variant::IoxSpinBoth));
    let mut session = Session {
        links: Vec::new(),
        peer: None,
        run: needs_iox.then(|| RunConfig::unique("bench")),
    };
    let mut specs = Vec::new();
    let mut pending: Vec<Option<Box<dyn Link>>> = Vec::new();
    let mut listeners: Vec<(usize, Kind, UnixListener, PathBuf)> = Vec::new();
    for (i, &(kind, variant)) in pairs.iter().enumerate() {
        let entries = kind.entries();
        match variant {
            Variant::Iox(_) | Variant::IoxSpinBoth => {
                let (wake, echo) = match variant {
                    Variant::Iox(w) => (w, Wake::Event),
                    _ => (Wake::Busy, Wake::Busy),
                };
                let run = session.run.as_ref().ok_or("no run")?;
                let tag = format!("p{i}");
                let link: Box<dyn Link> = with_payload!(kind, T => Box::new(IoxLink::<T> {
                    ping: iox::Ping::new(run, &tag, wake)?,
                    entries,
                }));
                pending.push(Some(link));
                // `Iox(_)`: the echo sleeps on the event, only the
                // measuring receiver (the ping side, whose receive ends the
                // recorded hop) may spin, so that two spinners do not
                // share two cores; `IoxSpinBoth`: both spin.
                specs.push(format!("iox:{}:{}:{tag}:{total}", echo.name(), kind.name()));
            }
            Variant::Uds => {
                let path = socket_path(i);
                let l = UnixListener::bind(&path)
                    .map_err(|e| format!("binding {}: {e}", path.display()))?;
                specs.push(format!("uds:{}:{}:{total}", kind.name(), path.display()));
                listeners.push((i, kind, l, path));
                pending.push(None);
            }
            Variant::Crossbeam => {
                let link: Box<dyn Link> =
                    with_payload!(kind, T => Box::new(CrossbeamLink::<T>::new(entries)));
                pending.push(Some(link));
            }
        }
    }
    let accepted = (|| -> Result<(), String> {
        if !specs.is_empty() {
            session.peer = Some(PeerGuard::spawn(peer_exe, &specs, session.run.as_ref())?);
        }
        // The peer connected every socket before saying "ready".
        for (i, kind, l, _) in &listeners {
            let (stream, _) = l.accept().map_err(|e| format!("accept: {e}"))?;
            let entries = kind.entries();
            let link: Box<dyn Link> = with_payload!(*kind, T => Box::new(UdsLink::<T> {
                link: uds::Link::new(stream)?,
                entries,
            }));
            pending[*i] = Some(link);
        }
        Ok(())
    })();
    for (_, _, _, path) in &listeners {
        let _ = std::fs::remove_file(path);
    }
    accepted?;
    session.links = pending.into_iter().flatten().collect();
    Ok(session)
}

/// How many rounds and how long.
#[derive(Debug, Clone)]
pub struct FloorConfig {
    /// Recorded back-to-back rounds per (payload, variant).
    pub rounds: u64,
    /// Back-to-back warm-up rounds (not recorded).
    pub warmup: u64,
    /// Time limit of one back-to-back (payload, variant), s: after it the
    /// run stops with fewer rounds (a busy-wait on a loaded machine can
    /// take milliseconds per round); the counts are reported.
    pub max_run_s: f64,
    /// Duration of the 10 Hz run, s (all variants at once, staggered).
    pub cadence_s: f64,
    /// The binary to run as the peer (`bench`, which has the `__peer` role).
    pub peer_exe: PathBuf,
    /// Payloads.
    pub kinds: Vec<Kind>,
    /// Back-to-back variants.
    pub back_to_back: Vec<Variant>,
    /// 10 Hz variants (empty: no 10 Hz run).
    pub cadence: Vec<Variant>,
}

/// Back to back: one peer per (payload, variant), `warmup + rounds` rounds.
pub fn back_to_back(cfg: &FloorConfig) -> Result<Vec<Measured>, String> {
    let mut out = Vec::new();
    for &kind in &cfg.kinds {
        for &variant in &cfg.back_to_back {
            let total = cfg.warmup + cfg.rounds;
            let mut s = open(&cfg.peer_exe, &[(kind, variant)], total)?;
            let mut rtt = new_histogram();
            let mut hop = new_histogram();
            let link = &mut s.links[0];
            let started = Instant::now();
            for i in 0..total {
                if i > cfg.warmup && started.elapsed().as_secs_f64() > cfg.max_run_s {
                    break;
                }
                let t0 = now_ns();
                link.send(i)
                    .map_err(|e| format!("{} {}: {e}", kind.name(), variant.name()))?;
                let h = link
                    .receive(i)
                    .map_err(|e| format!("{} {}: {e}", kind.name(), variant.name()))?;
                let t1 = now_ns();
                if i >= cfg.warmup {
                    rtt.record((t1 - t0).max(1)).map_err(|e| e.to_string())?;
                    hop.record(h.max(1)).map_err(|e| e.to_string())?;
                }
            }
            let faults = link.faults();
            drop(s);
            out.push(Measured {
                kind,
                variant,
                mode: Mode::BackToBack,
                rtt,
                hop,
                faults,
            });
        }
    }
    Ok(out)
}

/// At 10 Hz: every (payload, variant) at once, one round each per 100 ms
/// period, staggered by `100 ms / pairs`; the first period is a warm-up.
pub fn cadence(cfg: &FloorConfig) -> Result<Vec<Measured>, String> {
    let pairs: Vec<(Kind, Variant)> = cfg
        .kinds
        .iter()
        .flat_map(|&k| cfg.cadence.iter().map(move |&v| (k, v)))
        .collect();
    if pairs.is_empty() {
        return Ok(Vec::new());
    }
    let periods = (cfg.cadence_s * 10.0).round().max(1.0) as u64 + 1;
    let mut s = open(&cfg.peer_exe, &pairs, periods)?;
    let mut rtt: Vec<Histogram<u64>> = pairs.iter().map(|_| new_histogram()).collect();
    let mut hop: Vec<Histogram<u64>> = pairs.iter().map(|_| new_histogram()).collect();
    const PERIOD: u64 = 100_000_000;
    let slot = PERIOD / pairs.len() as u64;
    let t0 = now_ns() + 200_000_000;
    for k in 0..periods {
        for (i, link) in s.links.iter_mut().enumerate() {
            let target = t0 + k * PERIOD + i as u64 * slot;
            let now = now_ns();
            if target > now {
                std::thread::sleep(Duration::from_nanos(target - now));
            }
            let (kind, variant) = pairs[i];
            let ts = now_ns();
            link.send(k)
                .map_err(|e| format!("{} {}: {e}", kind.name(), variant.name()))?;
            let h = link
                .receive(k)
                .map_err(|e| format!("{} {}: {e}", kind.name(), variant.name()))?;
            let te = now_ns();
            if k > 0 {
                rtt[i].record((te - ts).max(1)).map_err(|e| e.to_string())?;
                hop[i].record(h.max(1)).map_err(|e| e.to_string())?;
            }
        }
    }
    let faults: Vec<u64> = s.links.iter().map(|l| l.faults()).collect();
    drop(s);
    Ok(pairs
        .into_iter()
        .zip(rtt.into_iter().zip(hop))
        .zip(faults)
        .map(|(((kind, variant), (rtt, hop)), faults)| Measured {
            kind,
            variant,
            mode: Mode::Cadence10Hz,
            rtt,
            hop,
            faults,
        })
        .collect())
}

/// Mean time of one `validate()` of a filled message of `kind`, ns.
pub fn validation_ns(kind: Kind) -> f64 {
    with_payload!(kind, T => {
        let mut m: Box<T> = bytemuck::zeroed_box();
        m.fill(1, kind.entries());
        let n = 500u64;
        let t0 = now_ns();
        for _ in 0..n {
            let _ = std::hint::black_box(std::hint::black_box(&*m).validate());
        }
        (now_ns() - t0) as f64 / n as f64
    })
}

/// Writes the histograms as an HdrHistogram interval log (V2, one
/// interval per histogram, tagged `<mode>.<payload>.<variant>.<rtt|hop>`).
pub fn write_log(path: &Path, measured: &[Measured]) -> Result<(), String> {
    use hdrhistogram::serialization::V2Serializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    let mut buf = Vec::new();
    let mut ser = V2Serializer::new();
    {
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment("v2xfuse transport floor, nanoseconds")
            .begin_log_with(&mut buf, &mut ser)
            .map_err(|e| e.to_string())?;
        for m in measured {
            for (metric, h) in [("rtt", &m.rtt), ("hop", &m.hop)] {
                let tag = format!(
                    "{}.{}.{}.{metric}",
                    m.mode.name(),
                    m.kind.name(),
                    m.variant.name()
                );
                let tag = Tag::new(&tag).ok_or_else(|| format!("bad tag {tag}"))?;
                w.write_histogram(h, Duration::ZERO, Duration::from_secs(1), Some(tag))
                    .map_err(|e| format!("{e:?}"))?;
            }
        }
    }
    std::fs::write(path, &buf).map_err(|e| format!("writing {}: {e}", path.display()))
}

/// The hidden `__peer` role: one echo thread per spec (`iox:<wake>:<payload>:<tag>:<total>`
/// with the run from the environment, or `uds:<payload>:<socket path>:<total>`);
/// prints `ready` once every port is open and every socket connected.
pub fn peer_main(specs: &[String]) -> ExitCode {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let mut threads = Vec::new();
    for spec in specs {
        let spec = spec.clone();
        let ready = ready_tx.clone();
        threads.push(std::thread::spawn(move || -> Result<(), String> {
            let r = echo_spec(&spec, &ready);
            if let Err(e) = &r {
                let _ = ready.send(Err(e.clone()));
            }
            r.map_err(|e| format!("{spec}: {e}"))
        }));
    }
    drop(ready_tx);
    for _ in 0..specs.len() {
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                eprintln!("bench peer: {e}");
                return ExitCode::FAILURE;
            }
            Err(_) => return ExitCode::FAILURE,
        }
    }
    println!("ready");
    let _ = std::io::stdout().flush();
    let mut ok = true;
    for t in threads {
        match t.join() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                eprintln!("bench peer: {e}");
                ok = false;
            }
            Err(_) => ok = false,
        }
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn echo_spec(
    spec: &str,
    ready: &std::sync::mpsc::Sender<Result<(), String>>,
) -> Result<(), String> {
    let parts: Vec<&str> = spec.split(':').collect();
    let bad = || format!("bad peer spec {spec:?}");
    let ready_ok = || ready.send(Ok(())).map_err(|e| e.to_string());
    match parts.as_slice() {
        ["iox", wake, kind, tag, total] => {
            let wake = Wake::parse(wake).ok_or_else(bad)?;
            let kind = Kind::parse(kind).ok_or_else(bad)?;
            let total: u64 = total.parse().map_err(|_| bad())?;
            let run = RunConfig::from_env().map_err(|e| e.to_string())?;
            with_payload!(kind, T => {
                let mut pong = iox::Pong::<T>::new(&run, tag, wake)?;
                ready_ok()?;
                for _ in 0..total {
                    pong.echo_one()?;
                }
                Ok(())
            })
        }
        ["uds", kind, rest @ ..] if rest.len() >= 2 => {
            let kind = Kind::parse(kind).ok_or_else(bad)?;
            let total: u64 = rest[rest.len() - 1].parse().map_err(|_| bad())?;
            let path = rest[..rest.len() - 1].join(":");
            let stream = UnixStream::connect(&path).map_err(|e| format!("connect {path}: {e}"))?;
            with_payload!(kind, T => {
                let mut link = uds::Link::<T>::new(stream)?;
                ready_ok()?;
                for _ in 0..total {
                    if !link.echo_one()? {
                        break;
                    }
                }
                Ok(())
            })
        }
        _ => Err(bad()),
    }
}
