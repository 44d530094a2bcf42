//! PNG plots of an evaluation: ROC per category, normal vs anomaly score histogram, and the
//! input vs reconstruction of the highest-scoring window.

use std::error::Error;
use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use sentinel_dataset::ranking::roc_points;
use sentinel_dataset::Category;
use sentinel_model::evaluation::EvalReport;
use sentinel_protocol::CHANNEL_NAMES;

type PlotResult = Result<(), Box<dyn Error>>;

/// Where the text font comes from (plotters draws text with ab_glyph from a TrueType file).
const FONT_CANDIDATES: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers a sans-serif font once; a typed error names the package to install.
fn register_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let path = FONT_CANDIDATES
                .iter()
                .find(|p| Path::new(p).exists())
                .ok_or_else(|| {
                    format!(
                        "no font for the plots: install fonts-dejavu-core (looked for {})",
                        FONT_CANDIDATES.join(", ")
                    )
                })?;
            let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
            // plotters keeps fonts for the process lifetime.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                .map_err(|_| format!("{path}: not a usable TrueType font"))
        })
        .clone()
        .map_err(|e| anyhow::anyhow!(e))
}

/// Writes the three plots next to `prefix` (`<prefix>-roc.png`, `-scores.png`,
/// `-reconstruction.png`) and returns their paths.
pub fn write_all(report: &EvalReport, prefix: &Path, title: &str) -> anyhow::Result<Vec<PathBuf>> {
    register_font()?;
    let with = |suffix: &str| {
        let mut name = prefix.as_os_str().to_owned();
        name.push(suffix);
        PathBuf::from(name)
    };
    let mut written = Vec::new();
    let roc = with("-roc.png");
    plot_roc(report, &roc, title).map_err(|e| anyhow::anyhow!("{}: {e}", roc.display()))?;
    written.push(roc);
    let hist = with("-scores.png");
    plot_histogram(report, &hist, title).map_err(|e| anyhow::anyhow!("{}: {e}", hist.display()))?;
    written.push(hist);
    if report.top_window.is_some() {
        let rec = with("-reconstruction.png");
        plot_reconstruction(report, &rec).map_err(|e| anyhow::anyhow!("{}: {e}", rec.display()))?;
        written.push(rec);
    }
    Ok(written)
}

type Chart<'a> = ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The legend box every plot uses.
fn legend(chart: &mut Chart<'_>, position: SeriesLabelPosition) -> PlotResult {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    Ok(())
}

fn scores_of(report: &EvalReport, category: i64) -> Vec<f32> {
    report
        .samples
        .iter()
        .filter(|s| s.category == category)
        .map(|s| s.score)
        .collect()
}

fn plot_roc(report: &EvalReport, path: &Path, title: &str) -> PlotResult {
    let root = BitMapBackend::new(path, (1000, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "ROC per category: {title} (mean AUROC {:.1} %)",
                100.0 * report.mean_auroc
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)?;
    chart
        .configure_mesh()
        .x_desc("false positive rate")
        .y_desc("true positive rate")
        .draw()?;
    chart.draw_series(LineSeries::new([(0.0, 0.0), (1.0, 1.0)], BLACK.mix(0.3)))?;
    let normal = scores_of(report, Category::Normal as i64);
    for (i, c) in report.per_category.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let points = roc_points(&normal, &scores_of(report, c.code));
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(format!("{} ({:.1} %)", c.name, 100.0 * c.auroc))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present()?;
    Ok(())
}

fn plot_histogram(report: &EvalReport, path: &Path, title: &str) -> PlotResult {
    let normal = scores_of(report, Category::Normal as i64);
    let anomalous: Vec<f32> = report
        .samples
        .iter()
        .filter(|s| s.category != Category::Normal as i64)
        .map(|s| s.score)
        .collect();
    let all = normal.iter().chain(&anomalous).copied();
    let lo = all
        .clone()
        .fold(f32::INFINITY, f32::min)
        .min(report.threshold) as f64;
    let hi = all.fold(f32::NEG_INFINITY, f32::max).max(report.threshold) as f64;
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let bins = 40usize;
    let width = (hi - lo) / bins as f64;
    let count = |v: &[f32]| {
        let mut c = vec![0usize; bins];
        for s in v {
            let b = (((*s as f64 - lo) / width) as usize).min(bins - 1);
            c[b] += 1;
        }
        c
    };
    let (cn, ca) = (count(&normal), count(&anomalous));
    let top = cn.iter().chain(&ca).copied().max().unwrap_or(1).max(1) as f64;
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Sample scores (max window AS): {title}"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..hi, 0f64..top * 1.1)?;
    chart
        .configure_mesh()
        .x_desc("anomaly score")
        .y_desc("test samples")
        .draw()?;
    for (counts, color, label) in [
        (&cn, BLUE.mix(0.5), "normal"),
        (&ca, RED.mix(0.5), "anomaly"),
    ] {
        chart
            .draw_series(counts.iter().enumerate().map(|(b, n)| {
                let x0 = lo + b as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width, *n as f64)], color.filled())
            }))?
            .label(format!("{label} ({})", counts.iter().sum::<usize>()))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled()));
    }
    let t = report.threshold as f64;
    chart
        .draw_series(LineSeries::new(
            [(t, 0.0), (t, top * 1.1)],
            BLACK.stroke_width(2),
        ))?
        .label(format!("threshold {t:.2}"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    Ok(())
}

fn plot_reconstruction(report: &EvalReport, path: &Path) -> PlotResult {
    let Some(top) = &report.top_window else {
        return Ok(());
    };
    let channels = CHANNEL_NAMES.len();
    let steps = top.input.len() / channels;
    let root = BitMapBackend::new(path, (1400, 1200)).into_drawing_area();
    root.fill(&WHITE)?;
    let (header, body) = root.split_vertically(40);
    header.draw(&Text::new(
        format!(
            "Highest-scoring window: sample {} ({}), window {}, AS {:.2} — input (black) vs reconstruction (red), normalized",
            top.sample,
            Category::from_code(top.category).map_or("?", |c| c.name()),
            top.window,
            top.score
        ),
        (10, 10),
        ("sans-serif", 18),
    ))?;
    for (c, area) in body.split_evenly((6, 2)).iter().enumerate() {
        let series = |v: &[f32]| -> Vec<(f64, f64)> {
            (0..steps)
                .map(|t| (t as f64, v[t * channels + c] as f64))
                .collect()
        };
        let (input, rec) = (series(&top.input), series(&top.reconstruction));
        let (lo, hi) = input
            .iter()
            .chain(&rec)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                (a.min(p.1), b.max(p.1))
            });
        let pad = ((hi - lo) * 0.1).max(1e-3);
        let mut chart = ChartBuilder::on(area)
            .caption(CHANNEL_NAMES[c], ("sans-serif", 14))
            .margin(6)
            .x_label_area_size(20)
            .y_label_area_size(40)
            .build_cartesian_2d(0f64..steps as f64, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .label_style(("sans-serif", 11))
            .draw()?;
        chart.draw_series(LineSeries::new(input, BLACK.stroke_width(1)))?;
        chart.draw_series(LineSeries::new(rec, RED.stroke_width(1)))?;
    }
    root.present()?;
    Ok(())
}

/// Time series in panels stacked one above the other, sharing the x axis: `sentinel plot`'s
/// input (the soak writes one as `panels.json`).
#[derive(Debug, serde::Deserialize)]
pub struct Panels {
    /// The figure's title.
    pub title: String,
    /// What the shared x axis is.
    pub x: String,
    /// One per row.
    pub panels: Vec<Panel>,
}

/// One row of [`Panels`].
#[derive(Debug, serde::Deserialize)]
pub struct Panel {
    /// Its caption.
    pub title: String,
    /// The y axis.
    pub unit: String,
    /// Its lines.
    pub series: Vec<NamedSeries>,
}

/// One line of a [`Panel`].
#[derive(Debug, serde::Deserialize)]
pub struct NamedSeries {
    /// The legend's name.
    pub name: String,
    /// (x, y) points.
    pub points: Vec<[f64; 2]>,
}

/// Writes `panels` as a PNG at `path`.
pub fn write_panels(panels: &Panels, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    plot_panels(panels, path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

fn plot_panels(panels: &Panels, path: &Path) -> PlotResult {
    let rows = panels.panels.len().max(1);
    let root = BitMapBackend::new(path, (1200, 300 * rows as u32 + 40)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, body) = root.split_vertically(40);
    top.titled(&panels.title, ("sans-serif", 22))?;
    let all = panels
        .panels
        .iter()
        .flat_map(|p| &p.series)
        .flat_map(|s| &s.points);
    let x_max = all.clone().map(|p| p[0]).fold(0.0, f64::max).max(1e-9);
    for (panel, area) in panels.panels.iter().zip(body.split_evenly((rows, 1))) {
        let ys = panel.series.iter().flat_map(|s| &s.points).map(|p| p[1]);
        let y_max = ys.clone().fold(0.0, f64::max);
        let y_min = ys.fold(f64::INFINITY, f64::min).min(0.0);
        let y_max = if y_max > y_min {
            y_max * 1.1
        } else {
            y_min + 1.0
        };
        let mut chart = ChartBuilder::on(&area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..x_max, y_min..y_max)?;
        chart
            .configure_mesh()
            .x_desc(&panels.x)
            .y_desc(&panel.unit)
            .draw()?;
        for (i, series) in panel.series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    series.points.iter().map(|p| (p[0], p[1])),
                    color.stroke_width(2),
                ))?
                .label(&series.name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    root.present()?;
    Ok(())
}

/// Options of `sentinel plot`.
#[derive(clap::Args, Debug)]
pub struct PlotArgs {
    /// A panels file: `{"title", "x", "panels": [{"title", "unit", "series": [{"name",
    /// "points": [[x, y], ...]}]}]}` (the soak writes one as panels.json).
    #[arg(value_name = "PANELS_JSON")]
    panels: PathBuf,
    /// The PNG to write.
    #[arg(long, value_name = "PNG")]
    out: PathBuf,
}

/// `sentinel plot`.
pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.panels)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.panels.display()))?;
    let panels: Panels = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: not a panels file: {e}", args.panels.display()))?;
    write_panels(&panels, &args.out)?;
    println!("{}", args.out.display());
    Ok(())
}
