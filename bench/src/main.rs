//! `bench`: the benchmark report of issue 16 (parts 4, 5, 8).
//!
//! ```text
//! cargo run --release -p bench -- all [--quick] [--out DIR] [--duration S] [--rounds N] [--ticks N]
//! cargo run --release -p bench -- transport [same flags]
//! cargo run --release -p bench -- pipeline  [same flags]
//! ```
//!
//! - `transport`: the transport floor (`bench::floor`) with the project's
//!   messages, back to back and at 10 Hz, between two processes over
//!   iceoryx2 (event wake-up, busy-wait) and a Unix socket, and between two
//!   threads over crossbeam.
//! - `pipeline`: `v2xfuse run` in process, lockstep and real time
//!   (`bench::pipeline`), and the fusion stage step on the ego's frame
//!   (`bench::fusion_frame`).
//! - `all`: both, then the targets with their ratios.
//!
//! Writes `bench.json` and the HdrHistogram interval logs of the transport
//! runs (`transport-back-to-back.hlog`, `transport-10hz.hlog`) into `--out`
//! (default `results/bench`), the pipeline runs' outputs under
//! `--out/pipeline/<mode>`. `--quick`: 2000 rounds, 10 s at 10 Hz, 100
//! lockstep ticks (under 2 minutes on 2 cores). The hidden first argument
//! `__peer` is the echo process of the transport floor.

use std::path::PathBuf;
use std::process::ExitCode;

use bench::floor::{self, FloorConfig, Measured, Variant};
use bench::iox::Wake;
use bench::payload::Kind;
use bench::pipeline::{self, PipelineRuns, RunOutcome, STAGES};
use bench::report::{self, Bound, Target, header, quantiles, row};
use serde_json::{Value, json};

const USAGE: &str = "usage: bench <all|transport|pipeline> [--quick] [--out DIR] [--duration S] [--rounds N] [--ticks N]
  all        transport floor + pipeline + fusion step + targets
  transport  the transport floor only
  pipeline   v2xfuse run (in-process, lockstep, realtime) + fusion step
  --quick    2000 rounds, 10 s at 10 Hz, 100 lockstep ticks, 500 fusion calls
  --out DIR  output directory (default results/bench)
  --duration S  10 Hz transport run and real-time pipeline run, seconds (default 60)
  --rounds N    back-to-back rounds per payload and variant (default 20000)
  --ticks N     recorded ticks of the lockstep and in-process runs (default 300)";

#[derive(Debug, Clone)]
struct Args {
    what: String,
    quick: bool,
    out: PathBuf,
    duration_s: f64,
    rounds: u64,
    ticks: u64,
    fusion_calls: usize,
}

fn parse(args: &[String]) -> Result<Args, String> {
    let what = args.first().ok_or("no subcommand")?.clone();
    if !["all", "transport", "pipeline"].contains(&what.as_str()) {
        return Err(format!("unknown subcommand {what:?}"));
    }
    let quick = args.iter().any(|a| a == "--quick");
    let mut a = Args {
        what,
        quick,
        out: PathBuf::from("results/bench"),
        duration_s: if quick { 10.0 } else { 60.0 },
        rounds: if quick { 2000 } else { 20_000 },
        ticks: if quick { 100 } else { 300 },
        fusion_calls: if quick { 500 } else { 3000 },
    };
    let mut it = args[1..].iter();
    while let Some(flag) = it.next() {
        let mut value = || {
            it.next()
                .cloned()
                .ok_or_else(|| format!("{flag} needs a value"))
        };
        match flag.as_str() {
            "--quick" => {}
            "--out" => a.out = PathBuf::from(value()?),
            "--duration" => {
                a.duration_s = value()?
                    .parse()
                    .map_err(|_| "--duration: a number of seconds")?;
            }
            "--rounds" => a.rounds = value()?.parse().map_err(|_| "--rounds: a number")?,
            "--ticks" => a.ticks = value()?.parse().map_err(|_| "--ticks: a number")?,
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if a.rounds == 0 || a.ticks == 0 || a.duration_s < 0.1 {
        return Err("--rounds, --ticks and --duration must be positive".into());
    }
    Ok(a)
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    if argv.first().map(String::as_str) == Some("__peer") {
        return floor::peer_main(&argv[1..]);
    }
    if argv.is_empty() || argv.iter().any(|a| a == "--help" || a == "-h") {
        println!("{USAGE}");
        return ExitCode::SUCCESS;
    }
    let args = match parse(&argv) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("bench: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("bench: {e}");
            ExitCode::FAILURE
        }
    }
}

/// What one invocation measured.
#[derive(Default)]
struct Results {
    b2b: Vec<Measured>,
    cadence: Vec<Measured>,
    pipeline: Option<PipelineRuns>,
    fusion: Option<(String, hdrhistogram::Histogram<u64>)>,
    fusion_cpu_us: Option<f64>,
}

fn run(args: &Args) -> Result<bool, String> {
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("creating {}: {e}", args.out.display()))?;
    let mut conditions = report::conditions();
    let started = std::time::Instant::now();
    println!(
        "bench {}{}: CPU {} | {} cores | profile {} | load {} | output {}",
        args.what,
        if args.quick { " --quick" } else { "" },
        conditions["cpu"].as_str().unwrap_or("?"),
        conditions["cores"],
        conditions["profile"].as_str().unwrap_or("?"),
        report::load(),
        args.out.display()
    );
    let mut ok = true;
    let mut res = Results::default();
    let mut validation = serde_json::Map::new();
    if args.what != "pipeline" {
        let cfg = FloorConfig {
            rounds: args.rounds,
            warmup: (args.rounds / 10).max(10),
            max_run_s: if args.quick { 2.0 } else { 15.0 },
            cadence_s: args.duration_s,
            peer_exe: std::env::current_exe().map_err(|e| e.to_string())?,
            kinds: Kind::ALL.to_vec(),
            back_to_back: Variant::BACK_TO_BACK.to_vec(),
            cadence: Variant::CADENCE.to_vec(),
        };
        for k in Kind::ALL {
            validation.insert(k.name().into(), json!(floor::validation_ns(k) / 1000.0));
        }
        res.b2b = floor::back_to_back(&cfg)?;
        print_floor(
            &format!(
                "transport floor, back to back: {} rounds after {} warm-up per payload and variant (or {:.0} s, then fewer: see count)",
                cfg.rounds, cfg.warmup, cfg.max_run_s
            ),
            &res.b2b,
            &validation,
        );
        floor::write_log(&args.out.join("transport-back-to-back.hlog"), &res.b2b)?;
        res.cadence = floor::cadence(&cfg)?;
        print_floor(
            &format!(
                "transport floor at 10 Hz: {:.0} s, one round per payload and variant every 100 ms (staggered {:.1} ms apart)",
                cfg.cadence_s,
                100.0 / (cfg.kinds.len() * cfg.cadence.len()) as f64
            ),
            &res.cadence,
            &validation,
        );
        floor::write_log(&args.out.join("transport-10hz.hlog"), &res.cadence)?;
        ok &= res.b2b.iter().chain(&res.cadence).all(|m| m.faults == 0);
    }
    if args.what != "transport" {
        match pipeline::run_all(&args.out.join("pipeline"), args.ticks, args.duration_s) {
            Ok(p) => res.pipeline = Some(p),
            Err(e) => {
                println!("\npipeline benchmark not run: {e}");
                ok = false;
            }
        }
        match bench::fusion_frame::study_frame(1, "high") {
            Ok(f) => {
                let (h, cpu_us) = bench::fusion_frame::time_fuse_ego(&f, args.fusion_calls);
                let label = format!(
                    "fusion ego frame step (fuse_ego in this process, greedy + ci, seed 1 V4 high, tick {}, {} tracks: 5 onboard lists + {} CPMs; CPU mean {cpu_us:.1} us/call)",
                    f.tick,
                    f.tracks(),
                    f.cpms.len()
                );
                res.fusion = Some((label, h));
                res.fusion_cpu_us = Some(cpu_us);
            }
            Err(e) => {
                println!("\nfusion ego frame not built: {e}");
                ok = false;
            }
        }
        print_pipeline(&res);
    }
    let targets = targets(&res);
    if args.what == "all" {
        println!("\n== targets (issue 16; measured, never asserted) ==");
        report::print_targets(&targets);
    }
    conditions["load_end"] = json!(report::load());
    conditions["elapsed_s"] = json!(started.elapsed().as_secs_f64());
    conditions["quick"] = json!(args.quick);
    let doc = json!({
        "conditions": conditions,
        "settings": {
            "rounds": args.rounds,
            "max_run_s": if args.quick { 2.0 } else { 15.0 },
            "warmup": (args.rounds / 10).max(10),
            "duration_s": args.duration_s,
            "lockstep_ticks": args.ticks,
            "warmup_ticks": pipeline::WARMUP_TICKS,
            "fusion_calls": args.fusion_calls,
            "typical_tracks": bench::payload::TYPICAL_TRACKS,
            "socket_bytes": "header + used entries (Payload::used_len), u32 length prefix, UnixStream",
            "hop": "echo's publish stamp to ping's receive, CLOCK_MONOTONIC across processes, before validation",
            "rtt": "ping's fill to the echo validated",
        },
        "transport": {
            "validate_us": validation,
            "back_to_back": res.b2b.iter().map(measured_json).collect::<Vec<_>>(),
            "cadence_10hz": res.cadence.iter().map(measured_json).collect::<Vec<_>>(),
        },
        "pipeline": res.pipeline.as_ref().map(pipeline_json),
        "fusion_ego_frame": res.fusion.as_ref().map(|(l, h)| json!({
            "what": l,
            "step": quantiles(h),
            "cpu_mean_us": res.fusion_cpu_us,
        })),
        "targets": targets.iter().map(Target::json).collect::<Vec<_>>(),
    });
    let path = args.out.join("bench.json");
    let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
    std::fs::write(&path, text).map_err(|e| format!("writing {}: {e}", path.display()))?;
    println!(
        "\nwrote {} ({:.0} s, load now {})",
        path.display(),
        started.elapsed().as_secs_f64(),
        report::load()
    );
    Ok(ok)
}

fn measured_json(m: &Measured) -> Value {
    json!({
        "payload": m.kind.name(),
        "label": m.kind.label(),
        "struct_bytes": m.kind.struct_bytes(),
        "socket_bytes": m.kind.used_bytes(),
        "variant": m.variant.name(),
        "mode": m.mode.name(),
        "hop": quantiles(&m.hop),
        "rtt": quantiles(&m.rtt),
        "faults": m.faults,
    })
}

fn find(ms: &[Measured], kind: Kind, variant: Variant) -> Option<&Measured> {
    ms.iter().find(|m| m.kind == kind && m.variant == variant)
}

fn p99(h: &hdrhistogram::Histogram<u64>) -> f64 {
    report::us(h.value_at_quantile(0.99))
}

fn print_floor(title: &str, ms: &[Measured], validation: &serde_json::Map<String, Value>) {
    println!("\n== {title} ==");
    println!(
        "   hop = one-way, publish stamp -> receive (CLOCK_MONOTONIC); rtt = fill -> echo validated; microseconds"
    );
    for k in Kind::ALL {
        let rows: Vec<&Measured> = ms.iter().filter(|m| m.kind == k).collect();
        if rows.is_empty() {
            continue;
        }
        println!(
            "\n {}: struct {} B (iceoryx2 chunk), socket sends {} B; validate() {:.1} us",
            k.label(),
            k.struct_bytes(),
            k.used_bytes(),
            validation[k.name()].as_f64().unwrap_or(f64::NAN)
        );
        println!("{}", header("variant", 38));
        for m in &rows {
            for (metric, h) in [("hop", &m.hop), ("rtt", &m.rtt)] {
                println!(
                    "{}{}",
                    row(
                        &format!("{} {metric}", m.variant.label()),
                        38,
                        Some(&quantiles(h))
                    ),
                    if m.faults > 0 {
                        format!("  faults {}", m.faults)
                    } else {
                        String::new()
                    }
                );
            }
        }
        if let (Some(i), Some(u)) = (
            find(ms, k, Variant::Iox(Wake::Event)),
            find(ms, k, Variant::Uds),
        ) {
            let mut line = format!(
                "  hop p99 socket/iceoryx2-event {:.2}x",
                p99(&u.hop) / p99(&i.hop).max(1e-3)
            );
            if let Some(b) = find(ms, k, Variant::Iox(Wake::Busy)) {
                line += &format!(
                    ", socket/iceoryx2-busy {:.2}x",
                    p99(&u.hop) / p99(&b.hop).max(1e-3)
                );
            }
            if let Some(b) = find(ms, k, Variant::IoxSpinBoth) {
                line += &format!(
                    ", socket/iceoryx2-busy-both {:.2}x",
                    p99(&u.hop) / p99(&b.hop).max(1e-3)
                );
            }
            if let Some(c) = find(ms, k, Variant::Crossbeam) {
                line += &format!(
                    "; hop p50 iceoryx2-event/crossbeam {:.2}x",
                    i.hop.value_at_quantile(0.5) as f64
                        / c.hop.value_at_quantile(0.5).max(1) as f64
                );
            }
            println!("{line}");
        }
    }
}

/// p50(input_to_output) - p50(processing) of a stage, us.
fn overhead_p50(r: &RunOutcome, stage: &str) -> Option<f64> {
    let io = r.metric(stage, "input_to_output")?["p50_us"].as_f64()?;
    let p = r.metric(stage, "processing")?["p50_us"].as_f64()?;
    Some(io - p)
}

fn print_stages(r: &RunOutcome, fusion: Option<&(String, hdrhistogram::Histogram<u64>)>) {
    const W: usize = 34;
    println!("{}", header("stage metric", W));
    for stage in STAGES {
        let Some(metrics) = r.latency["stages"][stage].as_object() else {
            println!("  {stage}: no latency recorded");
            continue;
        };
        for m in [
            "processing",
            "input_to_output",
            "since_tick",
            "hop",
            "end_to_end",
        ] {
            if m == "hop" && stage != "world" {
                println!("{}", row(&format!("{stage} hop"), W, metrics.get(m)));
            } else if let Some(q) = metrics.get(m) {
                println!("{}", row(&format!("{stage} {m}"), W, Some(q)));
            }
        }
        for (m, q) in metrics {
            if ![
                "processing",
                "input_to_output",
                "since_tick",
                "hop",
                "end_to_end",
            ]
            .contains(&m.as_str())
            {
                println!("{}", row(&format!("{stage} {m}"), W, Some(q)));
            }
        }
        if let Some(o) = overhead_p50(r, stage) {
            println!(
                "  {:<W$} {o:>9.1}   (p50 input_to_output - p50 processing)",
                format!("{stage} overhead p50")
            );
        }
    }
    if let Some((label, h)) = fusion {
        println!("{}", row("fusion ego frame step*", W, Some(&quantiles(h))));
        println!("   * {label}");
    }
    if let Some(p) = r.latency["processes"].as_object() {
        for (name, c) in p {
            println!(
                "   {name}: ticks {} deadline_misses {} incomplete {} late {} rejected {} gaps {}",
                c["ticks"],
                c["deadline_misses"],
                c["incomplete_ticks"],
                c["late_inputs"],
                c["rejected"],
                c["gaps"]
            );
        }
    }
}

fn print_pipeline(res: &Results) {
    let Some(p) = &res.pipeline else {
        if let Some((label, h)) = &res.fusion {
            println!("\n== fusion ego frame step ==");
            println!("{}", header("", 34));
            println!("{}", row("fusion ego frame step", 34, Some(&quantiles(h))));
            println!("   {label}");
        }
        return;
    };
    println!(
        "\n== pipeline: v2xfuse run, V4 high noise, seed default, 1 sensing shard; {} + {} warm-up ticks (lockstep, in-process), {} + {} (realtime) ==",
        p.lockstep.ticks,
        pipeline::WARMUP_TICKS,
        p.realtime.ticks,
        pipeline::WARMUP_TICKS
    );
    println!(
        "   run time = summary.json provenance elapsed_s (world start to last tick; process start-up excluded), per tick incl. warm-up ticks"
    );
    for r in [&p.in_process, &p.lockstep, &p.realtime] {
        println!(
            "  {:<11} {:>8.2} ms/tick  (run {:.2} s, command {:.2} s)",
            r.mode,
            r.ms_per_tick(),
            r.run_s,
            r.command_s
        );
    }
    println!(
        "  lockstep / in-process wall time per tick: {:.2}x",
        p.lockstep.ms_per_tick() / p.in_process.ms_per_tick().max(1e-9)
    );
    println!("\n lockstep (full rate), microseconds:");
    print_stages(&p.lockstep, res.fusion.as_ref());
    println!(
        "\n realtime 10 Hz (since_tick, end_to_end from the scheduled tick time), microseconds:"
    );
    print_stages(&p.realtime, res.fusion.as_ref());
}

fn pipeline_json(p: &PipelineRuns) -> Value {
    let one = |r: &RunOutcome| {
        let overhead: serde_json::Map<String, Value> = STAGES
            .iter()
            .filter_map(|s| overhead_p50(r, s).map(|o| (s.to_string(), json!(o))))
            .collect();
        json!({
            "ticks": r.ticks,
            "warmup_ticks": pipeline::WARMUP_TICKS,
            "run_s": r.run_s,
            "command_s": r.command_s,
            "ms_per_tick": r.ms_per_tick(),
            "overhead_p50_us": overhead,
            "latency": r.latency,
            "dir": r.dir.display().to_string(),
        })
    };
    json!({
        "in_process": one(&p.in_process),
        "lockstep": one(&p.lockstep),
        "realtime": one(&p.realtime),
        "lockstep_over_in_process": p.lockstep.ms_per_tick() / p.in_process.ms_per_tick().max(1e-9),
    })
}

fn targets(res: &Results) -> Vec<Target> {
    let mut t = Vec::new();
    let p = res.pipeline.as_ref();
    t.push(Target {
        name: "lockstep wall time per tick, processes / in-process".into(),
        value: p.map(|p| p.lockstep.ms_per_tick() / p.in_process.ms_per_tick().max(1e-9)),
        unit: "x",
        limit: 1.3,
        bound: Bound::AtMost,
        detail: p.map_or("pipeline not run".into(), |p| {
            format!(
                "{:.2} vs {:.2} ms/tick",
                p.lockstep.ms_per_tick(),
                p.in_process.ms_per_tick()
            )
        }),
    });
    let worst = p.and_then(|p| {
        STAGES
            .iter()
            .filter_map(|s| overhead_p50(&p.lockstep, s).map(|o| (*s, o)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    });
    t.push(Target {
        name: "per-stage overhead p50 (input_to_output - processing), lockstep".into(),
        value: worst.map(|w| w.1),
        unit: "us",
        limit: 100.0,
        bound: Bound::AtMost,
        detail: worst.map_or("n/a".into(), |w| format!("worst stage: {}", w.0)),
    });
    for k in Kind::ALL {
        let (i, u) = (
            find(&res.cadence, k, Variant::Iox(Wake::Event)),
            find(&res.cadence, k, Variant::Uds),
        );
        t.push(Target {
            name: format!("10 Hz hop p99, iceoryx2 / socket, {}", k.label()),
            value: i.zip(u).map(|(i, u)| p99(&i.hop) / p99(&u.hop).max(1e-3)),
            unit: "x",
            limit: 1.0,
            bound: Bound::AtMost,
            detail: i.zip(u).map_or("n/a".into(), |(i, u)| {
                format!("{:.1} vs {:.1} us", p99(&i.hop), p99(&u.hop))
            }),
        });
    }
    // The pipeline's own hops (recorded by the runtime per consuming stage
    // once it has a `hop` metric) against the socket hop of a typical
    // TrackList at 10 Hz.
    let sock = find(&res.cadence, Kind::TrackListTypical, Variant::Uds).map(|u| p99(&u.hop));
    let hop = p.and_then(|p| {
        STAGES
            .iter()
            .filter_map(|s| {
                p.realtime
                    .metric(s, "hop")
                    .and_then(|q| q["p99_us"].as_f64())
                    .map(|v| (*s, v))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
    });
    t.push(Target {
        name: "10 Hz pipeline hop p99 (worst stage) / socket (TrackList 30)".into(),
        value: hop.zip(sock).map(|(h, s)| h.1 / s.max(1e-3)),
        unit: "x",
        limit: 1.0,
        bound: Bound::AtMost,
        detail: match (hop, sock) {
            (Some(h), Some(s)) => format!("{}: {:.1} vs {s:.1} us", h.0, h.1),
            (None, _) => "no `hop` metric in latency.json yet".into(),
            _ => "socket not measured".into(),
        },
    });
    t.push(Target {
        name: "world since_tick p99, realtime 10 Hz".into(),
        value: p.and_then(|p| p.realtime.metric("world", "since_tick")?["p99_us"].as_f64()),
        unit: "us",
        limit: 200.0,
        bound: Bound::AtMost,
        detail: "pipeline realtime run".into(),
    });
    let (i, u) = (
        find(&res.b2b, Kind::TrackListFull, Variant::Iox(Wake::Event)),
        find(&res.b2b, Kind::TrackListFull, Variant::Uds),
    );
    t.push(Target {
        name: "back to back TrackList 256 hop p99, socket / iceoryx2 event".into(),
        value: i.zip(u).map(|(i, u)| p99(&u.hop) / p99(&i.hop).max(1e-3)),
        unit: "x",
        limit: 5.0,
        bound: Bound::AtLeast,
        detail: i.zip(u).map_or("n/a".into(), |(i, u)| {
            format!("{:.1} vs {:.1} us", p99(&u.hop), p99(&i.hop))
        }),
    });
    for (variant, what) in [
        (Variant::Iox(Wake::Busy), "busy-wait receiver"),
        (Variant::IoxSpinBoth, "busy-wait both sides"),
    ] {
        let b = find(&res.b2b, Kind::TrackListFull, variant);
        t.push(Target {
            name: format!("back to back TrackList 256 hop p99, socket / iceoryx2 {what}"),
            value: b.zip(u).map(|(b, u)| p99(&u.hop) / p99(&b.hop).max(1e-3)),
            unit: "x",
            limit: 5.0,
            bound: Bound::AtLeast,
            detail: b.zip(u).map_or("n/a".into(), |(b, u)| {
                format!("{:.1} vs {:.1} us", p99(&u.hop), p99(&b.hop))
            }),
        });
        t.push(Target {
            name: format!("back to back TrackList 256 hop p99, iceoryx2 {what}"),
            value: b.map(|b| p99(&b.hop)),
            unit: "us",
            limit: 5.0,
            bound: Bound::AtMost,
            detail: "opt-in busy-wait".into(),
        });
    }
    t.push(Target {
        name: "fusion ego frame p99".into(),
        value: res.fusion.as_ref().map(|(_, h)| p99(h)),
        unit: "us",
        limit: 200.0,
        bound: Bound::AtMost,
        detail: res
            .fusion
            .as_ref()
            .map_or("n/a".into(), |(l, h)| format!("{} calls, {l}", h.len())),
    });
    t
}
