//! `v2xfuse pdr`: the C-V2X Mode 4 PDR curve and its four error shares on a
//! 25 m grid from 0 to 1000 m (docs/model.md §4.3, CV2X.md). The model lives in
//! the `channel` crate; this module only parses arguments and prints.

use anyhow::Context;
use channel::cv2x::{Cv2xParams, PdrReport};

/// Arguments of `v2xfuse pdr`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Vehicle density beta, veh/m (the study's road: 60 veh/km = 0.06).
    #[arg(long, default_value_t = 0.06)]
    pub beta: f64,
    /// Transmit power, dBm.
    #[arg(long, default_value_t = 23.0)]
    pub power_dbm: f64,
    /// Print JSON: {"beta": f, "rows": [{"distance_m", "pdr", "hd", "sen", "pro", "col"}, ...]}.
    #[arg(long)]
    pub json: bool,
}

/// Runs `v2xfuse pdr`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let params = Cv2xParams {
        power_dbm: args.power_dbm,
        ..Cv2xParams::default()
    };
    let report = PdrReport::compute(&params, args.beta, 25.0, 1000.0)
        .context("computing the C-V2X Mode 4 PDR curve")?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.to_text(args.power_dbm));
    }
    Ok(())
}
