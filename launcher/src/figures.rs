//! The study's figures, drawn with plotters from a [`Summary`]:
//!
//! - `oar_<noise>`: OAR against distance from the ego, one line per
//!   scenario, one figure per noise level (docs/model.md §7);
//! - `loc_error`: box plots of the localisation error before fusion per
//!   scenario, grouped by noise level (whiskers p5/p95, box p25/p75,
//!   median line);
//! - `clusters_<noise>`: fused objects (clusters) per 50 m bin per
//!   scenario, with the V1 line dashed as the reference.
//!
//! Every figure is rendered twice into memory, as SVG (text stays SVG text)
//! and as PNG (text rasterised with the bundled DejaVu Sans, so no system
//! font is needed); [`crate::outputs`] writes them atomically. The PNG is
//! encoded with the `png` crate.
//!
//! Colours are fixed per scenario id (Okabe-Ito palette, readable with
//! the common colour-vision deficiencies) so a scenario looks the same in
//! every figure.

use std::sync::OnceLock;

use anyhow::{Context, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::summary::{ScenarioResult, Summary};

/// Width of every figure, px.
pub const WIDTH: u32 = 1000;
/// Height of every figure, px.
pub const HEIGHT: u32 = 650;

/// The bundled font; plotters' `ab_glyph` text path has no system fonts.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// The family name the figures ask for (registered to [`FONT`]).
const FAMILY: &str = "sans-serif";

/// The scenario ids in the order figures list them (docs/model.md §6).
const SCENARIOS: [&str; 6] = ["O1", "O2", "V1", "V2", "V3", "V4"];

/// One rendered figure.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File stem, e.g. `oar_high` (written as `oar_high.svg` and `.png`).
    pub name: String,
    /// The SVG document.
    pub svg: String,
    /// The PNG file bytes.
    pub png: Vec<u8>,
}

/// Renders every figure of the study (see the module doc for the list).
pub fn render_all(summary: &Summary) -> anyhow::Result<Vec<Figure>> {
    register_font()?;
    let mut plots = Vec::new();
    let noises = noise_levels(summary);
    for noise in &noises {
        plots.push(Plot::Oar { noise });
    }
    plots.push(Plot::LocError { noises: &noises });
    for noise in &noises {
        plots.push(Plot::Clusters { noise });
    }
    plots
        .iter()
        .map(|p| render(summary, p).with_context(|| format!("drawing figure {}", p.name())))
        .collect()
}

/// Registers [`FONT`] once for the process.
fn register_font() -> anyhow::Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(anyhow!(
            "the bundled font assets/DejaVuSans.ttf could not be loaded"
        ))
    }
}

/// Noise labels present in the results: `none`, `low`, `high` first, then
/// any other label in order of appearance.
fn noise_levels(summary: &Summary) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for known in ["none", "low", "high"] {
        if summary.results.iter().any(|r| r.noise == known) {
            out.push(known.to_string());
        }
    }
    for r in &summary.results {
        if !out.contains(&r.noise) {
            out.push(r.noise.clone());
        }
    }
    out
}

/// Results at one noise level in scenario order (known ids first).
fn at_noise<'a>(summary: &'a Summary, noise: &str) -> Vec<&'a ScenarioResult> {
    let mut rs: Vec<&ScenarioResult> = summary
        .results
        .iter()
        .filter(|r| r.noise == noise)
        .collect();
    rs.sort_by_key(|r| {
        SCENARIOS
            .iter()
            .position(|s| *s == r.scenario)
            .unwrap_or(SCENARIOS.len())
    });
    rs
}

/// The fixed colour of a scenario (Okabe-Ito; V1, the reference, black).
pub fn scenario_colour(scenario: &str) -> RGBColor {
    match scenario {
        "O1" => RGBColor(230, 159, 0),   // orange
        "O2" => RGBColor(213, 94, 0),    // vermillion
        "V1" => RGBColor(0, 0, 0),       // black: the reference
        "V2" => RGBColor(0, 114, 178),   // blue
        "V3" => RGBColor(0, 158, 115),   // bluish green
        "V4" => RGBColor(204, 121, 167), // reddish purple
        _ => RGBColor(128, 128, 128),
    }
}

/// A short description for legends (docs/model.md §6).
fn scenario_label(scenario: &str) -> String {
    let what = match scenario {
        "O1" => "onboard, ideal sensing",
        "O2" => "onboard, noisy sensing",
        "V1" => "V2X, ideal sensing & channel",
        "V2" => "V2X, noisy sensing, ideal channel",
        "V3" => "V2X, noisy sensing, C-V2X channel",
        "V4" => "V2X, noisy sensing, C-V2X + GNSS",
        _ => return scenario.to_string(),
    };
    format!("{scenario}: {what}")
}

/// The figures to draw.
enum Plot<'a> {
    Oar { noise: &'a str },
    LocError { noises: &'a [String] },
    Clusters { noise: &'a str },
}

impl Plot<'_> {
    fn name(&self) -> String {
        match self {
            Plot::Oar { noise } => format!("oar_{noise}"),
            Plot::LocError { .. } => "loc_error".to_string(),
            Plot::Clusters { noise } => format!("clusters_{noise}"),
        }
    }
}

/// Renders one figure to SVG and PNG in memory.
fn render(summary: &Summary, plot: &Plot) -> anyhow::Result<Figure> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw(summary, plot, &root)?;
        root.present()?;
    }
    let mut rgb = vec![0u8; WIDTH as usize * HEIGHT as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        draw(summary, plot, &root)?;
        root.present()?;
    }
    Ok(Figure {
        name: plot.name(),
        svg,
        png: png::encode_rgb(WIDTH, HEIGHT, &rgb)?,
    })
}

fn draw<DB: DrawingBackend>(
    summary: &Summary,
    plot: &Plot,
    root: &DrawingArea<DB, Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    match plot {
        Plot::Oar { noise } => draw_oar(summary, noise, root),
        Plot::LocError { noises } => draw_loc_error(summary, noises, root),
        Plot::Clusters { noise } => draw_clusters(summary, noise, root),
    }
}

fn font(size: f64) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

/// Line style of a scenario: 2 px, V1 (the reference) 3 px.
fn stroke(scenario: &str) -> ShapeStyle {
    let width = if scenario == "V1" { 3 } else { 2 };
    scenario_colour(scenario).stroke_width(width)
}

/// Whether a scenario has ideal sensing (O1, V1): drawn underneath with
/// larger hollow markers, so a noisy scenario on top of it stays visible.
fn is_ideal(scenario: &str) -> bool {
    matches!(scenario, "O1" | "V1")
}

/// Draw order: ideal scenarios first (underneath).
fn draw_order<'a>(rs: &[&'a ScenarioResult]) -> Vec<&'a ScenarioResult> {
    let mut out: Vec<&ScenarioResult> = rs
        .iter()
        .copied()
        .filter(|r| is_ideal(&r.scenario))
        .collect();
    out.extend(rs.iter().copied().filter(|r| !is_ideal(&r.scenario)));
    out
}

/// The markers of one scenario's points.
fn markers<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    scenario: &str,
    pts: &[(f64, f64)],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let colour = scenario_colour(scenario);
    if is_ideal(scenario) {
        chart.draw_series(
            pts.iter()
                .map(|&p| Circle::new(p, 7, colour.stroke_width(2))),
        )?;
    } else {
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
    }
    Ok(())
}

fn metres(v: &f64) -> String {
    format!("{v:.0}")
}

/// The x extent of a set of bins (at least 0-500 m).
fn x_extent<'a>(bins: impl Iterator<Item = &'a [f64; 2]>) -> (f64, f64) {
    let (mut lo, mut hi) = (0.0_f64, 500.0_f64);
    for b in bins {
        if b[0].is_finite() {
            lo = lo.min(b[0]);
        }
        if b[1].is_finite() {
            hi = hi.max(b[1]);
        }
    }
    (lo, hi)
}

fn runs_note(summary: &Summary) -> String {
    format!("{} runs, seed {}", summary.runs, summary.seed)
}

fn draw_oar<DB: DrawingBackend>(
    summary: &Summary,
    noise: &str,
    root: &DrawingArea<DB, Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let rs = at_noise(summary, noise);
    let (x0, x1) = x_extent(rs.iter().flat_map(|r| r.oar.iter().map(|b| &b.bin_m)));
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "Object awareness ratio vs distance, {noise} noise ({})",
                runs_note(summary)
            ),
            font(24.0),
        )
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc("distance from the ego (m, centre of 50 m bin)")
        .y_desc("OAR")
        .x_labels(11)
        .x_label_formatter(&metres)
        .y_labels(11)
        .label_style(font(16.0))
        .axis_desc_style(font(18.0))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let points = |r: &ScenarioResult| -> Vec<(f64, f64)> {
        r.oar
            .iter()
            .filter(|b| b.oar.is_finite())
            .map(|b| (0.5 * (b.bin_m[0] + b.bin_m[1]), b.oar.clamp(0.0, 1.0)))
            .collect()
    };
    // Ideal scenarios underneath, unlabelled; the legend in scenario order.
    for r in rs.iter().filter(|r| is_ideal(&r.scenario)) {
        let pts = points(r);
        chart.draw_series(LineSeries::new(pts.iter().copied(), stroke(&r.scenario)))?;
        markers(&mut chart, &r.scenario, &pts)?;
    }
    for r in &rs {
        // An ideal scenario's line is already drawn: only its legend entry.
        let pts = if is_ideal(&r.scenario) {
            Vec::new()
        } else {
            points(r)
        };
        let style = stroke(&r.scenario);
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), style))?
            .label(scenario_label(&r.scenario))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        markers(&mut chart, &r.scenario, &pts)?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::MiddleRight)
}

/// The legend box every line figure shares.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .label_font(font(15.0))
        .draw()?;
    Ok(())
}

fn draw_clusters<DB: DrawingBackend>(
    summary: &Summary,
    noise: &str,
    root: &DrawingArea<DB, Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let rs = at_noise(summary, noise);
    let (x0, x1) = x_extent(
        rs.iter()
            .flat_map(|r| r.clusters_by_bin.iter().map(|b| &b.bin_m)),
    );
    let ymax = rs
        .iter()
        .flat_map(|r| r.clusters_by_bin.iter().map(|b| b.clusters))
        .filter(|c| c.is_finite())
        .fold(0.0_f64, f64::max);
    // Head room for the legend above the lines.
    let ymax = if ymax > 0.0 { ymax * 1.45 } else { 1.0 };
    let mut chart = ChartBuilder::on(root)
        .caption(
            format!(
                "Fused objects per 50 m bin, {noise} noise ({})",
                runs_note(summary)
            ),
            font(24.0),
        )
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0.0..ymax)?;
    chart
        .configure_mesh()
        .x_desc("distance from the ego (m, centre of 50 m bin)")
        .y_desc("clusters (fused objects) per bin, mean per tick")
        .x_labels(11)
        .x_label_formatter(&metres)
        .label_style(font(16.0))
        .axis_desc_style(font(18.0))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    // The reference last so it stays visible on top.
    let mut ordered: Vec<&ScenarioResult> = draw_order(&rs)
        .into_iter()
        .filter(|r| r.scenario != "V1")
        .collect();
    ordered.extend(rs.iter().copied().filter(|r| r.scenario == "V1"));
    for r in ordered {
        let pts: Vec<(f64, f64)> = r
            .clusters_by_bin
            .iter()
            .filter(|b| b.clusters.is_finite())
            .map(|b| (0.5 * (b.bin_m[0] + b.bin_m[1]), b.clusters))
            .collect();
        let style = stroke(&r.scenario);
        if r.scenario == "V1" {
            let label = format!("{} (reference)", scenario_label("V1"));
            chart
                .draw_series(DashedLineSeries::new(pts.iter().copied(), 10, 6, style))?
                .label(label)
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (10, 0)], style)
                        + PathElement::new(vec![(14, 0), (24, 0)], style)
                });
        } else {
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), style))?
                .label(scenario_label(&r.scenario))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
            markers(&mut chart, &r.scenario, &pts)?;
        }
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)
}

fn draw_loc_error<DB: DrawingBackend>(
    summary: &Summary,
    noises: &[String],
    root: &DrawingArea<DB, Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    // Slots along x: the scenarios of each noise group, a gap between groups.
    struct Slot<'a> {
        centre: f64,
        r: &'a ScenarioResult,
    }
    let mut slots = Vec::new();
    let mut groups = Vec::new(); // (label, first x, last x)
    let mut x = 0.0;
    for noise in noises {
        let rs = at_noise(summary, noise);
        if rs.is_empty() {
            continue;
        }
        let first = x;
        for r in rs {
            slots.push(Slot { centre: x + 0.5, r });
            x += 1.0;
        }
        groups.push((noise.as_str(), first, x));
        x += 1.0;
    }
    let xmax = (x - 1.0).max(1.0);
    let ymax = slots
        .iter()
        .map(|s| s.r.loc_error_m.p95)
        .filter(|v| v.is_finite())
        .fold(0.0_f64, f64::max);
    let ymax = if ymax > 0.0 { ymax * 1.1 } else { 1.0 };

    let mut chart = ChartBuilder::on(root)
        .caption(
            format!("Localisation error before fusion ({})", runs_note(summary)),
            font(24.0),
        )
        .margin(20)
        .x_label_area_size(65)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..xmax, 0.0..ymax)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .x_label_formatter(&|_| String::new())
        .y_desc("localisation error (m)")
        .label_style(font(16.0))
        .axis_desc_style(font(18.0))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;

    let half = 0.3;
    for s in &slots {
        let p = s.r.loc_error_m;
        if ![p.p5, p.p25, p.p50, p.p75, p.p95]
            .iter()
            .all(|v| v.is_finite())
        {
            continue;
        }
        let colour = scenario_colour(&s.r.scenario);
        let line = colour.stroke_width(2);
        let c = s.centre;
        // Whiskers p5-p25 and p75-p95 with caps.
        chart.draw_series([
            PathElement::new(vec![(c, p.p5), (c, p.p25)], line),
            PathElement::new(vec![(c, p.p75), (c, p.p95)], line),
            PathElement::new(vec![(c - half / 2.0, p.p5), (c + half / 2.0, p.p5)], line),
            PathElement::new(vec![(c - half / 2.0, p.p95), (c + half / 2.0, p.p95)], line),
        ])?;
        chart.draw_series([
            Rectangle::new(
                [(c - half, p.p25), (c + half, p.p75)],
                colour.mix(0.3).filled(),
            ),
            Rectangle::new([(c - half, p.p25), (c + half, p.p75)], line),
        ])?;
        chart.draw_series([PathElement::new(
            vec![(c - half, p.p50), (c + half, p.p50)],
            BLACK.stroke_width(3),
        )])?;
    }
    // Group separators.
    for w in groups.windows(2) {
        let xs = 0.5 * (w[0].2 + w[1].1);
        chart.draw_series([PathElement::new(
            vec![(xs, 0.0), (xs, ymax)],
            RGBColor(170, 170, 170).stroke_width(1),
        )])?;
    }
    // Category labels below the axis, in pixel coordinates of the root.
    let name_style = font(16.0).pos(Pos::new(HPos::Center, VPos::Top));
    let group_style = font(18.0).pos(Pos::new(HPos::Center, VPos::Top));
    for s in &slots {
        let (px, py) = chart.backend_coord(&(s.centre, 0.0));
        root.draw(&Text::new(
            s.r.scenario.clone(),
            (px, py + 10),
            name_style.clone(),
        ))?;
    }
    for (label, first, last) in &groups {
        let (px, py) = chart.backend_coord(&(0.5 * (first + last), 0.0));
        root.draw(&Text::new(
            format!("{label} noise"),
            (px, py + 36),
            group_style.clone(),
        ))?;
    }
    // A key to the box.
    let key = font(14.0).pos(Pos::new(HPos::Right, VPos::Top));
    let (kx, ky) = chart.backend_coord(&(xmax, ymax));
    root.draw(&Text::new(
        "box: p25-p75, bar: median, whiskers: p5-p95".to_string(),
        (kx - 8, ky + 8),
        key,
    ))?;
    Ok(())
}

/// PNG encoding of the rendered RGB buffer, with the `png` crate.
pub mod png {
    /// Encodes `rgb` (row-major, 3 bytes per pixel) as a PNG file.
    pub fn encode_rgb(width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<Vec<u8>> {
        let mut out = Vec::new();
        let mut enc = ::png::Encoder::new(&mut out, width, height);
        enc.set_color(::png::ColorType::Rgb);
        enc.set_depth(::png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        w.write_image_data(rgb)?;
        w.finish()?;
        Ok(out)
    }
}

/// Colours of the variants of a sweep, in variant order (Okabe-Ito; the
/// first variant, the reference, black).
const VARIANT_COLOURS: [RGBColor; 8] = [
    RGBColor(0, 0, 0),
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(230, 159, 0),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(240, 228, 66),
];

/// One line of [`render_variant_oar`]: a variant's name and its OAR per
/// bin (`(bin, oar)`).
pub type VariantLine = (String, Vec<([f64; 2], f64)>);

/// The sweep's figure (`v2xfuse sweep`): OAR against distance for one
/// scenario and noise level, one line per variant (the first, the
/// reference, black and thicker). `name` is the file stem.
pub fn render_variant_oar(
    name: &str,
    title: &str,
    lines: &[VariantLine],
) -> anyhow::Result<Figure> {
    register_font()?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        draw_variant_oar(title, lines, &root)?;
        root.present()?;
    }
    let mut rgb = vec![0u8; WIDTH as usize * HEIGHT as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        draw_variant_oar(title, lines, &root)?;
        root.present()?;
    }
    Ok(Figure {
        name: name.to_string(),
        svg,
        png: png::encode_rgb(WIDTH, HEIGHT, &rgb)?,
    })
}

fn draw_variant_oar<DB: DrawingBackend>(
    title: &str,
    lines: &[VariantLine],
    root: &DrawingArea<DB, Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (x0, x1) = x_extent(lines.iter().flat_map(|l| l.1.iter().map(|p| &p.0)));
    let mut chart = ChartBuilder::on(root)
        .caption(title, font(22.0))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc("distance from the ego (m, centre of 50 m bin)")
        .y_desc("OAR")
        .x_labels(11)
        .x_label_formatter(&metres)
        .y_labels(11)
        .label_style(font(16.0))
        .axis_desc_style(font(18.0))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (i, (label, bins)) in lines.iter().enumerate() {
        let colour = VARIANT_COLOURS[i % VARIANT_COLOURS.len()];
        let style = colour.stroke_width(if i == 0 { 3 } else { 2 });
        let pts: Vec<(f64, f64)> = bins
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(b, v)| (0.5 * (b[0] + b[1]), v.clamp(0.0, 1.0)))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), style))?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        if i == 0 {
            chart.draw_series(
                pts.iter()
                    .map(|&p| Circle::new(p, 7, colour.stroke_width(2))),
            )?;
        } else {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
        }
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerLeft)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_pixels_decode_back() {
        let (w, h) = (7u32, 5u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let bytes = png::encode_rgb(w, h, &rgb).unwrap();
        let dec = ::png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (w, h));
        assert_eq!(&buf[..info.buffer_size()], &rgb[..]);
    }

    #[test]
    fn scenario_colours_are_distinct() {
        let cs: Vec<RGBColor> = SCENARIOS.iter().map(|s| scenario_colour(s)).collect();
        for i in 0..cs.len() {
            for j in i + 1..cs.len() {
                assert_ne!(cs[i], cs[j], "{} and {}", SCENARIOS[i], SCENARIOS[j]);
            }
        }
    }

    #[test]
    fn noise_levels_in_canonical_order() {
        let mut s = crate::outputs::tests::synthetic();
        s.results.reverse();
        s.results[0].noise = "none".into();
        s.results[1].noise = "extreme".into();
        assert_eq!(noise_levels(&s), ["none", "low", "high", "extreme"]);
        let figs = render_all(&s).unwrap();
        let names: Vec<&str> = figs.iter().map(|f| f.name.as_str()).collect();
        assert!(names.contains(&"oar_extreme") && names.contains(&"clusters_none"));
    }

    #[test]
    fn empty_summary_still_draws() {
        let mut s = crate::outputs::tests::synthetic();
        s.results.clear();
        s.v2x.clear();
        let figs = render_all(&s).unwrap();
        assert_eq!(figs.len(), 1, "only loc_error, with no boxes");
        // NaN values are skipped, not drawn.
        let mut s = crate::outputs::tests::synthetic();
        s.results[0].oar[0].oar = f64::NAN;
        s.results[0].loc_error_m.p50 = f64::NAN;
        s.results[0].clusters_by_bin[0].clusters = f64::INFINITY;
        assert_eq!(render_all(&s).unwrap().len(), 5);
    }
}
