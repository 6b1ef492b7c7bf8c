//! `v2xfuse fuse`: fuses one frame of track lists read as JSON on stdin and
//! prints the fused clusters as JSON on stdout (format: `fusion::json`), so
//! a frame can be replayed through several algorithms and compared.

use std::io::Read;

use anyhow::Context;

/// Arguments of `v2xfuse fuse`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Association algorithm (greedy, hungarian, auction).
    #[arg(long, default_value = "greedy")]
    pub association: String,
    /// Fusion rule (ci, ci-full-trace, ci-det, fast-ci, weighted-average).
    #[arg(long, default_value = "ci")]
    pub fusion: String,
    /// Euclidean gate, metres (default 5; only with --gate-kind euclidean).
    #[arg(long)]
    pub gate: Option<f64>,
    /// Gate kind (euclidean, mahalanobis).
    #[arg(long, default_value = "euclidean")]
    pub gate_kind: String,
    /// Mahalanobis gate threshold on d^2 (default 9.2103; only with
    /// --gate-kind mahalanobis).
    #[arg(long)]
    pub gate_d2: Option<f64>,
}

/// Largest frame read from stdin, bytes (64 MiB: about 200 000 tracks).
pub const MAX_INPUT_BYTES: u64 = 64 << 20;

/// Runs `v2xfuse fuse`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = fusion::FusionConfig {
        association: args.association,
        fusion: args.fusion,
        gate: args.gate_kind,
        ..Default::default()
    };
    // Each gate option belongs to one gate kind: refused with the other,
    // not ignored.
    match (cfg.gate.as_str(), args.gate, args.gate_d2) {
        ("mahalanobis", Some(g), _) => anyhow::bail!(
            "--gate {g}: the Euclidean gate in metres does not apply with --gate-kind mahalanobis; use --gate-d2"
        ),
        ("euclidean", _, Some(d)) => anyhow::bail!(
            "--gate-d2 {d}: the Mahalanobis threshold does not apply with --gate-kind euclidean; use --gate"
        ),
        _ => {}
    }
    if let Some(g) = args.gate {
        cfg.gate_m = g;
    }
    if let Some(d) = args.gate_d2 {
        cfg.mahalanobis_threshold = d;
    }
    let mut stage = fusion::Fusion::new(&cfg).context("invalid fusion options")?;
    let mut text = String::new();
    std::io::stdin()
        .take(MAX_INPUT_BYTES + 1)
        .read_to_string(&mut text)
        .context("reading stdin")?;
    if text.len() as u64 > MAX_INPUT_BYTES {
        anyhow::bail!(
            "the frame on stdin is larger than {MAX_INPUT_BYTES} bytes (the input limit of v2xfuse fuse)"
        );
    }
    let frame = fusion::json::parse_frame(&text).context("reading the frame on stdin")?;
    let result = stage.fuse_sources(&frame.sources, frame.ego);
    let out = fusion::json::to_output(&result);
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
