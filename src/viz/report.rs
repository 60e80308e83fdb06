//! `flywheel report`: a Markdown page with PNG charts of a run, for people who are not at a
//! viewer. It reads artifacts (never writes them): evaluation summaries as success bars with
//! their Wilson intervals, learning curves, training losses and world-model fidelity. Which
//! file of an artifact holds what is each stage kind's declaration ([`Chart`]); nothing here
//! knows a kind.
//! Charts are drawn with plotters into an RGB buffer with a bundled DejaVu Sans subset
//! (`assets/`), so no system font is needed.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde_json::Value;

use super::VizError;
use crate::data::scalars::read_columns;

/// A stage of the run: its name, artifact directory, and the charts its kind declares.
pub struct StageArtifact {
    pub name: String,
    pub dir: PathBuf,
    pub charts: &'static [Chart],
}

/// What a stage kind's artifact can show in a report, and where in it (paths are relative to
/// the artifact). The report knows these file formats, not the kinds that write them.
#[derive(Clone, Copy, Debug)]
pub enum Chart {
    /// Success with its 95% interval per policy, as bars, from a summary
    /// (`{"policies": {NAME: {"success_rate", "ci_low", "ci_high", "episodes"}}}`), with a
    /// Markdown table printed beside it.
    Success {
        summary: &'static str,
        table: &'static str,
    },
    /// A learning curve: column `y` against `x` of a Parquet table. Every stage's curve with
    /// the same `figure` goes into one chart, titled `title`.
    Curve {
        figure: &'static str,
        title: &'static str,
        file: &'static str,
        x: &'static str,
        y: &'static str,
        /// A fixed y axis (a success rate: 0 to 1); `None`: the data's range.
        y_range: Option<(f64, f64)>,
        /// Each stage's curve on a panel of its own with a log axis (losses of different
        /// models, on scales of their own; a fine-tune's rounds share a panel).
        log_panels: bool,
    },
    /// Open-loop PSNR by horizon against copying the last frame (and against another
    /// episode's actions), from a fidelity JSON (`horizons`, `psnr`, `psnr_copy_last`,
    /// optional `psnr_other_actions` and `reward_auc`).
    Fidelity { file: &'static str },
}

const WIDTH: u32 = 900;
const HEIGHT: u32 = 420;
const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans-subset.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bundled font is known good; a failure would only lose the labels.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES);
    });
}

fn fail(path: &Path, e: impl std::fmt::Display) -> VizError {
    VizError {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// The chart's pixels, drawn by `draw`, saved as PNG at `path`.
fn chart(
    path: &Path,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<(), VizError> {
    chart_sized(path, HEIGHT, draw)
}

/// [`chart`], `height` pixels tall.
fn chart_sized(
    path: &Path,
    height: u32,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<(), VizError> {
    register_font();
    let mut pixels = vec![0u8; (WIDTH * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(path, e))?;
        draw(&root).map_err(|e| fail(path, e))?;
        root.present().map_err(|e| fail(path, e))?;
    }
    let png =
        crate::data::trajectory::encode_png(&pixels, WIDTH, height).map_err(|e| fail(path, e))?;
    std::fs::write(path, png).map_err(|e| fail(path, e))
}

fn series_colour(i: usize) -> RGBColor {
    const COLOURS: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    COLOURS[i % COLOURS.len()]
}

/// Every chart's frame: title, margins, room for the axis labels.
fn framed<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    title: &str,
) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
    let mut builder = ChartBuilder::on(root);
    builder
        .caption(title, (FONT, 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60);
    builder
}

/// Named (x, y) series on one chart.
type Series = Vec<(String, Vec<(f64, f64)>)>;

fn line_chart(
    path: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    y_range: Option<(f64, f64)>,
    series: &Series,
) -> Result<(), VizError> {
    let points = || {
        series
            .iter()
            .flat_map(|(_, p)| p.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let Some(((x0, x1), (y0, y1))) = extent(points()) else {
        return Err(fail(path, "nothing to plot"));
    };
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    let (low, high) = y_range.unwrap_or((y0 - pad, y1 + pad));
    let (whole, x_ticks) = x_ticks(points().map(|(x, _)| *x), (x0, x1));
    let x1 = x1.max(x0 + 1.0);
    chart(path, |root| {
        let e = |e: &dyn std::fmt::Display| e.to_string();
        let mut chart = framed(root, title)
            .build_cartesian_2d(x0..x1, low..high)
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_labels(x_ticks)
            .x_label_formatter(&|x| {
                if whole {
                    format!("{x:.0}")
                } else {
                    format!("{x}")
                }
            })
            .label_style((FONT, 13))
            .draw()
            .map_err(|x| e(&x))?;
        for (i, (name, points)) in series.iter().enumerate() {
            let colour = series_colour(i);
            // A long noisy curve (a success rate per iteration) faint, and its moving average
            // over 5 points on it, so several curves stay apart.
            let smoothed = points.len() > 20;
            if smoothed {
                chart
                    .draw_series(LineSeries::new(
                        points.iter().copied(),
                        colour.mix(0.25).stroke_width(1),
                    ))
                    .map_err(|x| e(&x))?;
            }
            let line: Vec<(f64, f64)> = if smoothed {
                moving_average(points, 5)
            } else {
                points.clone()
            };
            let label = if smoothed {
                format!("{name} (mean of 5)")
            } else {
                name.clone()
            };
            chart
                .draw_series(LineSeries::new(line, colour.stroke_width(2)))
                .map_err(|x| e(&x))?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
        // The legend where the curves are not: they mostly rise, so the lower right is
        // empty for a success rate and the upper right for a falling loss.
        let rising = series.iter().all(|(_, p)| match (p.first(), p.last()) {
            (Some(a), Some(b)) => b.1 >= a.1,
            _ => true,
        });
        chart
            .configure_series_labels()
            .position(if rising {
                SeriesLabelPosition::LowerRight
            } else {
                SeriesLabelPosition::UpperRight
            })
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|x| e(&x))
    })
}

/// The x and y ranges of `points`; `None` for none.
fn extent<'a>(points: impl Iterator<Item = &'a (f64, f64)>) -> Option<((f64, f64), (f64, f64))> {
    let mut found = None;
    for &(x, y) in points {
        let ((x0, x1), (y0, y1)) = found.get_or_insert(((x, x), (y, y)));
        (*x0, *x1, *y0, *y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    found
}

/// Each point's y replaced by the mean of the `window` points centred on it (fewer at the
/// ends).
fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let half = window / 2;
    (0..points.len())
        .map(|i| {
            let part = &points[i.saturating_sub(half)..(i + half + 1).min(points.len())];
            let mean = part.iter().map(|p| p.1).sum::<f64>() / part.len() as f64;
            (points[i].0, mean)
        })
        .collect()
}

/// One panel per stage (a stage's rounds, `finetune@1`, `finetune@2`, share one), each on
/// a log axis of its own: losses of different models are on different scales.
/// Whether the `xs` (within `range`) are all whole numbers (steps, iterations) and how many
/// x ticks to draw: for whole numbers no more than there are, so no label repeats.
fn x_ticks(mut xs: impl Iterator<Item = f64>, (x0, x1): (f64, f64)) -> (bool, usize) {
    if xs.all(|x| x.fract() == 0.0) {
        (true, ((x1 - x0) as usize + 1).clamp(2, 10))
    } else {
        (false, 10)
    }
}

fn panel_chart(
    path: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    series: &Series,
) -> Result<(), VizError> {
    // (the panel's stage, its curves: (colour index, name, points))
    type Curve<'a> = (usize, &'a String, &'a Vec<(f64, f64)>);
    let mut panels: Vec<(String, Vec<Curve<'_>>)> = Vec::new();
    for (i, (name, points)) in series.iter().enumerate() {
        let group = name.split('@').next().unwrap_or(name).to_owned();
        match panels.iter_mut().find(|(g, _)| *g == group) {
            Some((_, members)) => members.push((i, name, points)),
            None => panels.push((group, vec![(i, name, points)])),
        }
    }
    if panels.is_empty() {
        return Err(fail(path, "nothing to plot"));
    }
    let height = (60 + 240 * panels.len() as u32).max(HEIGHT);
    chart_sized(path, height, |root| {
        let e = |e: &dyn std::fmt::Display| e.to_string();
        let root = root.titled(title, (FONT, 20)).map_err(|x| e(&x))?;
        let areas = root.split_evenly((panels.len(), 1));
        for (area, (group, members)) in areas.iter().zip(&panels) {
            let points = || {
                members
                    .iter()
                    .flat_map(|(_, _, p)| p.iter())
                    .filter(|(x, y)| x.is_finite() && y.is_finite() && *y > 0.0)
            };
            let Some(((x0, x1), (y0, y1))) = extent(points()) else {
                continue;
            };
            // log10 of the loss on a linear axis, labelled with the loss: ticks at round
            // values however narrow the range (a log axis labels only its decades).
            let (l0, l1) = (y0.log10(), y1.log10());
            let pad = ((l1 - l0) * 0.05).max(0.01);
            let mut chart = ChartBuilder::on(area)
                .caption(group, (FONT, 15))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(x0..x1.max(x0 + 1.0), (l0 - pad)..(l1 + pad))
                .map_err(|x| e(&x))?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(format!("{y_label} (log scale)"))
                .x_labels(x_ticks(points().map(|(x, _)| *x), (x0, x1)).1)
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_labels(6)
                .y_label_formatter(&|l| format!("{:.3}", 10f64.powf(*l)))
                .label_style((FONT, 12))
                .draw()
                .map_err(|x| e(&x))?;
            for (i, name, points) in members {
                let colour = series_colour(*i);
                chart
                    .draw_series(LineSeries::new(
                        points
                            .iter()
                            .filter(|(_, y)| *y > 0.0)
                            .map(|&(x, y)| (x, y.log10())),
                        colour.stroke_width(1),
                    ))
                    .map_err(|x| e(&x))?
                    .label(name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FONT, 12))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|x| e(&x))?;
        }
        Ok(())
    })
}

/// One bar per policy with its 95% interval as a whisker, and its success in imagination
/// as a hollow diamond where the evaluation has one.
struct Bar {
    label: String,
    value: f64,
    low: f64,
    high: f64,
    imagined: Option<f64>,
}

/// A policy's family by its name, which sets its colour: BC, the rounds refined in
/// imagination, the oracle, online PPO, the expert, anything else.
fn family_colour(name: &str) -> RGBColor {
    let families: [(&[&str], RGBColor); 5] = [
        (&["oracle"], RGBColor(148, 103, 189)),
        (&["online"], RGBColor(44, 160, 44)),
        (&["expert", "scripted"], RGBColor(127, 127, 127)),
        (&["refine", "round"], RGBColor(214, 39, 40)),
        (&["bc", "pretrain"], RGBColor(31, 119, 180)),
    ];
    families
        .iter()
        .find(|(keys, _)| keys.iter().any(|k| name.contains(k)))
        .map_or(RGBColor(140, 86, 75), |(_, c)| *c)
}

/// Horizontal bars, one row per policy (labels never run together), coloured by family.
fn bar_chart(path: &Path, title: &str, bars: &[Bar]) -> Result<(), VizError> {
    let n = bars.len();
    let height = (90 + 34 * n as u32).max(HEIGHT);
    // Row i from the top: the first policy first.
    let row = |i: usize| (n - 1 - i) as f64;
    let imagined = bars.iter().any(|b| b.imagined.is_some());
    chart_sized(path, height, |root| {
        let e = |e: &dyn std::fmt::Display| e.to_string();
        // Room on the left for the policies' names.
        let mut chart = framed(root, title)
            .y_label_area_size(260)
            .build_cartesian_2d(0.0..1.08, -0.6..(n as f64 - 0.4))
            .map_err(|x| e(&x))?;
        let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(n.max(1))
            .y_label_formatter(&|y| {
                let r = y.round();
                if (y - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < n {
                    labels[n - 1 - r as usize].clone()
                } else {
                    String::new()
                }
            })
            .x_labels(11)
            .x_label_formatter(&|x| format!("{:.0}%", 100.0 * x))
            .x_desc(if imagined {
                "bars: success in the environment, 95% Wilson interval; diamonds: success in imagination"
            } else {
                "success in the environment, 95% Wilson interval"
            })
            .label_style((FONT, 13))
            .draw()
            .map_err(|x| e(&x))?;
        for (i, bar) in bars.iter().enumerate() {
            let y = row(i);
            let colour = family_colour(&bar.label);
            let value = if bar.value.is_finite() {
                bar.value
            } else {
                0.0
            };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(0.0, y - 0.32), (value, y + 0.32)],
                    colour.mix(0.8).filled(),
                )))
                .map_err(|x| e(&x))?;
            if bar.low.is_finite() && bar.high.is_finite() {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(bar.low, y), (bar.high, y)],
                        BLACK.stroke_width(2),
                    )))
                    .map_err(|x| e(&x))?;
                chart
                    .draw_series([bar.low, bar.high].map(|x| {
                        PathElement::new(vec![(x, y - 0.12), (x, y + 0.12)], BLACK.stroke_width(2))
                    }))
                    .map_err(|x| e(&x))?;
            }
            let text = if bar.value.is_finite() {
                format!("{:.1}%", 100.0 * bar.value)
            } else {
                "-".to_owned()
            };
            let right = if bar.high.is_finite() {
                bar.high
            } else {
                value
            };
            chart
                .draw_series(std::iter::once(Text::new(
                    text,
                    ((right + 0.01).min(1.0), y + 0.3),
                    (FONT, 13).into_font().color(&BLACK),
                )))
                .map_err(|x| e(&x))?;
            if let Some(v) = bar.imagined {
                chart
                    .draw_series(std::iter::once(
                        EmptyElement::at((v, y))
                            + PathElement::new(diamond(0, 0), BLACK.stroke_width(2)),
                    ))
                    .map_err(|x| e(&x))?;
            }
        }
        Ok(())
    })
}

/// A hollow diamond's outline around a point, in pixels.
fn diamond(x: i32, y: i32) -> Vec<(i32, i32)> {
    vec![(x, y - 7), (x + 7, y), (x, y + 7), (x - 7, y), (x, y - 7)]
}

fn read_json(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// A curve `(x, y)` from a small Parquet table's columns.
fn curve(path: &Path, x: &str, y: &str) -> Option<Vec<(f64, f64)>> {
    let columns = read_columns(path).ok()?;
    let column = |name: &str| columns.iter().find(|(n, _)| n == name).map(|(_, v)| v);
    Some(
        column(x)?
            .iter()
            .copied()
            .zip(column(y)?.iter().copied())
            .collect(),
    )
}

/// Writes `out/report.md` and its charts; returns the report's path.
pub fn write_report(
    title: &str,
    stages: &[StageArtifact],
    out: &Path,
) -> Result<PathBuf, VizError> {
    std::fs::create_dir_all(out).map_err(|e| fail(out, e))?;
    let mut md = format!("# {title}\n\n");
    success_sections(stages, out, &mut md)?;
    curve_sections(stages, out, &mut md)?;
    fidelity_sections(stages, out, &mut md)?;
    let path = out.join("report.md");
    std::fs::write(&path, md).map_err(|e| fail(&path, e))?;
    Ok(path)
}

/// Every stage's charts, with the stage that declares each.
fn charts(stages: &[StageArtifact]) -> impl Iterator<Item = (&StageArtifact, Chart)> {
    stages
        .iter()
        .flat_map(|s| s.charts.iter().map(move |c| (s, *c)))
}

/// One bar chart of success with its table per evaluation summary.
fn success_sections(stages: &[StageArtifact], out: &Path, md: &mut String) -> Result<(), VizError> {
    for (stage, chart) in charts(stages) {
        let Chart::Success { summary, table } = chart else {
            continue;
        };
        let Some(summary) = read_json(&stage.dir.join(summary)) else {
            continue;
        };
        let mut bars = Vec::new();
        if let Some(policies) = summary["policies"].as_object() {
            for (name, p) in policies {
                let get = |k: &str| p[k].as_f64().unwrap_or(f64::NAN);
                // The real-episode budget in the label, where the policy spent one.
                let label = match p["real_episodes"].as_u64() {
                    Some(n) => format!("{name} ({n} real)"),
                    None => name.clone(),
                };
                bars.push(Bar {
                    label,
                    value: get("success_rate"),
                    low: get("ci_low"),
                    high: get("ci_high"),
                    imagined: p["imagined_success_rate"].as_f64(),
                });
            }
        }
        let file = format!("{}_success.png", stage.name);
        let episodes = summary["policies"]
            .as_object()
            .and_then(|p| p.values().next())
            .and_then(|p| p["episodes"].as_u64())
            .unwrap_or(0);
        bar_chart(
            &out.join(&file),
            &format!(
                "{}: ground-truth success ({episodes} held-out episodes)",
                stage.name
            ),
            &bars,
        )?;
        let _ = write!(
            md,
            "## {}: evaluation\n\n![success]({file})\n\n",
            stage.name
        );
        if let Ok(table) = std::fs::read_to_string(stage.dir.join(table)) {
            // Its headings under this section's.
            for line in table.lines() {
                if line.starts_with('#') {
                    md.push_str("##");
                }
                md.push_str(line);
                md.push('\n');
            }
            md.push('\n');
        }
    }
    Ok(())
}

/// The curves, one chart per figure in the order the figures first appear; a figure's
/// title and axes are its first curve's.
fn curve_sections(stages: &[StageArtifact], out: &Path, md: &mut String) -> Result<(), VizError> {
    struct Figure {
        name: &'static str,
        title: &'static str,
        axes: (&'static str, &'static str),
        y_range: Option<(f64, f64)>,
        log_panels: bool,
        series: Series,
    }
    let mut figures: Vec<Figure> = Vec::new();
    for (stage, chart) in charts(stages) {
        let Chart::Curve {
            figure,
            title,
            file,
            x,
            y,
            y_range,
            log_panels,
        } = chart
        else {
            continue;
        };
        let Some(points) = curve(&stage.dir.join(file), x, y) else {
            continue;
        };
        let at = match figures.iter().position(|f| f.name == figure) {
            Some(at) => at,
            None => {
                figures.push(Figure {
                    name: figure,
                    title,
                    axes: (x, y),
                    y_range,
                    log_panels,
                    series: Vec::new(),
                });
                figures.len() - 1
            }
        };
        figures[at].series.push((stage.name.clone(), points));
    }
    for figure in figures {
        let (file, title) = (format!("{}.png", figure.name), figure.title);
        let (x, y) = figure.axes;
        let y = y.replace('_', " ");
        if figure.log_panels {
            panel_chart(&out.join(&file), title, (x, &y), &figure.series)?;
        } else {
            line_chart(
                &out.join(&file),
                title,
                (x, &y),
                figure.y_range,
                &figure.series,
            )?;
        }
        let _ = write!(md, "## {}\n\n![{title}]({file})\n\n", upper_first(title));
    }
    Ok(())
}

/// One PSNR chart per fidelity report, with the reward model's AUC.
fn fidelity_sections(
    stages: &[StageArtifact],
    out: &Path,
    md: &mut String,
) -> Result<(), VizError> {
    for (stage, chart) in charts(stages) {
        let Chart::Fidelity { file } = chart else {
            continue;
        };
        let Some(f) = read_json(&stage.dir.join(file)) else {
            continue;
        };
        let numbers = |k: &str| -> Vec<f64> {
            f[k].as_array()
                .map(|a| a.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect())
                .unwrap_or_default()
        };
        let horizons = numbers("horizons");
        let pair = |k: &str| horizons.iter().copied().zip(numbers(k)).collect::<Vec<_>>();
        let mut series = vec![
            ("world model".to_owned(), pair("psnr")),
            ("copy last frame".to_owned(), pair("psnr_copy_last")),
        ];
        if f.get("psnr_other_actions").is_some() {
            series.push((
                "world model, another episode's actions".to_owned(),
                pair("psnr_other_actions"),
            ));
        }
        let file = format!("{}_psnr.png", stage.name);
        line_chart(
            &out.join(&file),
            &format!("{}: open-loop PSNR on held-out episodes", stage.name),
            ("horizon (steps)", "PSNR (dB)"),
            None,
            &series,
        )?;
        let _ = write!(
            md,
            "## {}: world-model fidelity\n\n![psnr]({file})\n\n",
            stage.name
        );
        if let Some(auc) = f["reward_auc"].as_f64() {
            let _ = writeln!(md, "Reward model AUC on held-out frames: {auc:.3}.\n");
        }
    }
    Ok(())
}

fn upper_first(text: &str) -> String {
    let mut chars = text.chars();
    chars
        .next()
        .map(|c| c.to_uppercase().collect::<String>() + chars.as_str())
        .unwrap_or_default()
}
