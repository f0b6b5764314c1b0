//! The figures (drawn with plotters, as SVG and PNG) of the results; the `plot` command
//! and `smcd run` call them.
//!
//! - control (the shape of the appendix's Fig. 4): mean end-effector error against time
//!   with ±1σ shaded bands, one line per method; a linear and a log-scale panel.
//! - look-ahead (the layout of Fig. 10): one panel per burn-in length, MSE against
//!   look-ahead steps, one line per method, methods ordered by performance.
//! - sweep heat-maps (like the appendix's Fig. 1, 2 and 8): a metric over each pair of
//!   swept parameters, averaged over the others, one panel per pair on a shared colour
//!   scale (logarithmic when the metric spans a factor of 4 or more).
//!
//! Colour says the adaptation (SMCD blue, none orange, gradient descent green, oracles
//! black/grey; the latent-variable model LV+N red), the line style the model (multi-task
//! solid, Reptile dashed). Text is drawn
//! with an embedded DejaVu Sans (plotters' `ab_glyph`), so PNGs have text on machines
//! without system fonts.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use smcd_sim::drone::{Label, OperatorGroup};
use smcd_sim::methods::{Adaptation, ArmMethod, Training};
use smcd_sim::sweep::{Axis, SweepRow, SweepSpec, marginal_means, pair_means};

use crate::cli::ImageFormat;
use crate::results::{ControlOutput, DroneOutput, InterpretOutput, PredictOutput};

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| anyhow!("the embedded font could not be loaded"));
    });
    result
}

/// A tick label with three significant digits and no trailing zeros.
fn tick(v: &f64) -> String {
    let v = *v;
    if v == 0.0 || !v.is_finite() {
        return "0".into();
    }
    let decimals = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A figure title (and an optional subtitle, one line per `\n`-separated part) above the
/// panels; returns the rest.
fn titled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: Option<&str>,
) -> Result<DrawingArea<DB, Shift>> {
    let sub_lines: Vec<&str> = subtitle.map(|s| s.lines().collect()).unwrap_or_default();
    let height = 46 + 30 * sub_lines.len() as u32;
    let (top, rest) = root.split_vertically(height);
    let (w, _) = top.dim_in_pixel();
    let center =
        |size| TextStyle::from((FAMILY, size).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    top.draw(&Text::new(
        title.to_string(),
        (w as i32 / 2, 10),
        center(26),
    ))
    .map_err(err)?;
    for (i, line) in sub_lines.iter().enumerate() {
        let y = 44 + 30 * i as i32;
        top.draw(&Text::new(line.to_string(), (w as i32 / 2, y), center(20)))
            .map_err(err)?;
    }
    Ok(rest)
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}

/// How a method is drawn.
#[derive(Debug, Clone, Copy)]
struct Look {
    color: RGBColor,
    dashed: bool,
}

/// The look of the method labelled `label` (the `index`-th in its figure): colour by
/// adaptation, dashes for Reptile and Oracle+PF; a label smcd does not know gets a colour
/// of its own.
fn look(label: &str, index: usize) -> Look {
    const OTHERS: [RGBColor; 4] = [
        RGBColor(23, 190, 207),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
    ];
    let (color, dashed) = match label.parse::<ArmMethod>() {
        Ok(ArmMethod::Oracle) => (RGBColor(0, 0, 0), false),
        Ok(ArmMethod::OraclePf) => (RGBColor(127, 127, 127), true),
        Ok(ArmMethod::LatentVariable) => (RGBColor(214, 39, 40), false),
        Ok(ArmMethod::Learned(m)) => (
            match m.adaptation {
                Adaptation::Smcd => RGBColor(31, 119, 180),
                Adaptation::None => RGBColor(255, 127, 14),
                Adaptation::Gd => RGBColor(44, 160, 44),
            },
            m.training == Training::Reptile,
        ),
        Err(_) => (OTHERS[index % OTHERS.len()], false),
    };
    Look { color, dashed }
}

/// Draw one line (solid or dashed), with markers if asked.
fn draw_line<DB, X, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
    points: Vec<(f64, f64)>,
    look: Look,
    markers: bool,
) -> Result<()>
where
    DB: DrawingBackend,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let style = look.color.stroke_width(3);
    if look.dashed {
        chart
            .draw_series(DashedLineSeries::new(points.clone(), 12, 7, style))
            .map_err(err)?;
    } else {
        chart
            .draw_series(LineSeries::new(points.clone(), style))
            .map_err(err)?;
    }
    if markers {
        chart
            .draw_series(
                points
                    .iter()
                    .map(|&p| Circle::new(p, 5, look.color.filled())),
            )
            .map_err(err)?;
    }
    Ok(())
}

/// A legend in its own column: a line sample and the label per method, top to bottom.
fn legend_column<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    heading: &str,
    entries: &[(String, Look)],
) -> Result<()> {
    let text =
        |size| TextStyle::from((FAMILY, size).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    let top = 90;
    area.draw(&Text::new(heading.to_string(), (10, top), text(20)))
        .map_err(err)?;
    for (i, (label, lk)) in entries.iter().enumerate() {
        let y = top + 36 + 32 * i as i32;
        let style = lk.color.stroke_width(3);
        if lk.dashed {
            area.draw(&DashedPathElement::new(vec![(12, y), (52, y)], 9, 5, style))
                .map_err(err)?;
        } else {
            area.draw(&PathElement::new(vec![(12, y), (52, y)], style))
                .map_err(err)?;
        }
        area.draw(&Text::new(label.clone(), (62, y), text(20)))
            .map_err(err)?;
    }
    Ok(())
}

/// One panel of the control figure on `area`, with y coordinates `y`; `bands` shades ±1σ.
fn control_panel<DB, YR>(
    area: &DrawingArea<DB, Shift>,
    out: &ControlOutput,
    caption: &str,
    y: YR,
    y_floor: f64,
    bands: bool,
) -> Result<()>
where
    DB: DrawingBackend,
    YR: AsRangedCoord<Value = f64>,
    YR::CoordDescType: ValueFormatter<f64>,
{
    let methods = out.methods();
    let t_max = out
        .results
        .iter()
        .map(|r| r.time_s)
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 24))
        .margin(18)
        .x_label_area_size(60)
        .y_label_area_size(80)
        .build_cartesian_2d(0f64..t_max, y)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("end-effector error (m)")
        .y_labels(12)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .axis_desc_style((FAMILY, 22))
        .label_style((FAMILY, 18))
        .x_labels(11)
        // The log axis's minor lines crowd near each power of ten: leave them out there.
        .light_line_style(if bands {
            RGBColor(245, 245, 245)
        } else {
            WHITE
        })
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err)?;
    if bands {
        for (i, m) in methods.iter().enumerate() {
            let s = out.series(m);
            let lk = look(m, i);
            let mut band: Vec<(f64, f64)> = s
                .iter()
                .map(|r| (r.time_s, r.mean_error_m + r.std_error_m))
                .collect();
            band.extend(
                s.iter()
                    .rev()
                    .map(|r| (r.time_s, (r.mean_error_m - r.std_error_m).max(y_floor))),
            );
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band,
                    lk.color.mix(0.08).filled(),
                )))
                .map_err(err)?;
        }
    }
    for (i, m) in methods.iter().enumerate() {
        let pts = out
            .series(m)
            .iter()
            .map(|r| (r.time_s, r.mean_error_m.max(y_floor)))
            .collect();
        draw_line(&mut chart, pts, look(m, i), false)?;
    }
    Ok(())
}

fn control_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    out: &ControlOutput,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let reps = out.config.experiment.repetitions;
    let (dt, speed) = (out.config.dt_s, out.config.target_speed_rad_s);
    let (k1, k2) = (
        out.config.experiment.control.k1,
        out.config.experiment.control.k2,
    );
    let title =
        "Closed-loop control of a two-link arm with a telescoping link, following a moving target";
    let sub = format!(
        "mean end-effector error over {reps} repetitions; dt = {dt} s, target speed {speed} rad/s, K1 = {k1}, K2 = {k2}"
    );
    let root = titled(&root, title, Some(&sub))?;
    let (w, _) = root.dim_in_pixel();
    let (plots, legend) = root.split_horizontally(w.saturating_sub(190));
    let panels = plots.split_evenly((1, 2));
    // Linear: the initial error (the same for every method) sets the scale.
    let at0 = out
        .results
        .iter()
        .filter(|r| r.step == 0)
        .map(|r| r.mean_error_m + r.std_error_m)
        .fold(0.0f64, f64::max);
    let all = out
        .results
        .iter()
        .map(|r| r.mean_error_m + r.std_error_m)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let y_max = if at0 > 0.0 {
        (1.1 * at0).min(all * 1.05).max(at0)
    } else {
        all.max(1e-6)
    };
    control_panel(
        &panels[0],
        out,
        "mean ± 1σ (shaded)",
        0f64..y_max,
        0.0,
        true,
    )?;
    // Log: means only, from a bit below the smallest mean to the largest.
    let means: Vec<f64> = out
        .results
        .iter()
        .map(|r| r.mean_error_m)
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let lo = means.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = means.iter().copied().fold(0.0f64, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo / 1.3, hi * 1.3)
    } else {
        (1e-3, 10.0)
    };
    control_panel(
        &panels[1],
        out,
        "means, log scale",
        (lo..hi).log_scale(),
        lo,
        false,
    )?;
    let entries: Vec<(String, Look)> = out
        .methods()
        .iter()
        .enumerate()
        .map(|(i, m)| (m.clone(), look(m, i)))
        .collect();
    legend_column(&legend, "method", &entries)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Methods ordered by their mean log MSE over the grid (best first).
fn by_performance(out: &PredictOutput) -> Vec<String> {
    let mut scored: Vec<(f64, String)> = out
        .methods()
        .into_iter()
        .map(|m| {
            let v: Vec<f64> = out
                .results
                .iter()
                .filter(|r| r.method == m && r.mse > 0.0)
                .map(|r| r.mse.ln())
                .collect();
            (v.iter().sum::<f64>() / v.len().max(1) as f64, m)
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    scored.into_iter().map(|(_, m)| m).collect()
}

fn lookahead_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    out: &PredictOutput,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let tasks = out.config.lookahead.n_tasks;
    let title = format!("Look-ahead prediction error on {tasks} held-out arms");
    let sub = "MSE over the LS steps after BS burn-in steps; M: multi-task, R: Reptile, LV: latent variable (VRNN); S: SMCD, N: none, G: gradient descent";
    let root = titled(&root, &title, Some(sub))?;
    let (w, _) = root.dim_in_pixel();
    let (plots, legend) = root.split_horizontally(w.saturating_sub(190));
    let (bss, lss) = out.axes();
    let order = by_performance(out);
    let methods = out.methods();
    let hi = out
        .results
        .iter()
        .map(|r| r.mse)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let hi = if hi > 0.0 { hi * 1.1 } else { 1.0 };
    // LS values are evenly spaced categories (1, 5, 10, 20 would crowd a linear axis).
    let x_hi = lss.len().saturating_sub(1) as f64;
    let ls_label = |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < lss.len() {
            lss[i as usize].to_string()
        } else {
            String::new()
        }
    };
    let n = bss.len().max(1);
    let panels = plots.split_evenly((1, n));
    for (&bs, area) in bss.iter().zip(panels.iter()) {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("burn-in BS = {bs} steps"), (FAMILY, 24))
            .margin(14)
            .x_label_area_size(55)
            .y_label_area_size(75)
            .build_cartesian_2d(-0.4..(x_hi + 0.4), 0.0..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("look-ahead steps LS")
            .y_desc("MSE (m²)")
            .axis_desc_style((FAMILY, 20))
            .label_style((FAMILY, 17))
            .x_labels(lss.len() + 1)
            .x_label_formatter(&ls_label)
            .y_labels(10)
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(245, 245, 245))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()
            .map_err(err)?;
        for m in &order {
            let i = methods.iter().position(|x| x == m).unwrap_or(0);
            let pts: Vec<(f64, f64)> = lss
                .iter()
                .enumerate()
                .filter_map(|(j, &ls)| out.cell(m, bs, ls).map(|c| (j as f64, c.mse)))
                .collect();
            draw_line(&mut chart, pts, look(m, i), true)?;
        }
    }
    let entries: Vec<(String, Look)> = order
        .iter()
        .map(|m| {
            let i = methods.iter().position(|x| x == m).unwrap_or(0);
            (m.clone(), look(m, i))
        })
        .collect();
    legend_column(&legend, "best first", &entries)?;
    root.present().map_err(err)?;
    Ok(())
}

fn extension(f: ImageFormat) -> &'static str {
    match f {
        ImageFormat::Svg => "svg",
        ImageFormat::Png => "png",
    }
}

/// Which figure.
#[derive(Debug, Clone, Copy)]
enum Figure<'a> {
    Control(&'a ControlOutput),
    Lookahead(&'a PredictOutput),
    Heatmap(&'a Heatmaps),
    DroneLookahead(&'a DroneOutput),
    DroneInterpret(&'a DroneOutput),
    LinkMasks(&'a InterpretOutput),
    Ant(&'a smcd_sim::ant::ExperimentResult),
}

fn draw_on<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, fig: Figure<'_>) -> Result<()> {
    match fig {
        Figure::Control(o) => control_figure(root, o),
        Figure::Lookahead(o) => lookahead_figure(root, o),
        Figure::Heatmap(h) => heatmap_figure(root, h),
        Figure::DroneLookahead(o) => drone_lookahead_figure(root, o),
        Figure::DroneInterpret(o) => drone_interpret_figure(root, o),
        Figure::LinkMasks(o) => link_masks_figure(root, o),
        Figure::Ant(o) => ant_figure(root, o),
    }
}

fn save_figure(
    fig: Figure<'_>,
    stem: &Path,
    formats: &[ImageFormat],
    size: (u32, u32),
) -> Result<Vec<PathBuf>> {
    register_font()?;
    let mut written = Vec::new();
    for &f in formats {
        let mut path = stem.as_os_str().to_owned();
        path.push(".");
        path.push(extension(f));
        let path = PathBuf::from(path);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        match f {
            ImageFormat::Svg => draw_on(SVGBackend::new(&path, size).into_drawing_area(), fig),
            ImageFormat::Png => draw_on(BitMapBackend::new(&path, size).into_drawing_area(), fig),
        }
        .with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// The control figure as `<stem>.svg` / `<stem>.png`.
pub fn save_control(
    out: &ControlOutput,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Vec<PathBuf>> {
    save_figure(Figure::Control(out), stem, formats, (2100, 850))
}

/// The look-ahead figure as `<stem>.svg` / `<stem>.png`.
pub fn save_lookahead(
    out: &PredictOutput,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Vec<PathBuf>> {
    let (bss, _) = out.axes();
    let w = (470 * bss.len().max(1) as u32).max(1100) + 240;
    save_figure(Figure::Lookahead(out), stem, formats, (w, 720))
}

// ---- The drone study (appendix B) and the two-link masks (A.5) ----

/// The look-ahead RMSE grid of `smcd drone run`: one row of panels per operator group
/// (known, unknown), one panel per burn-in ratio, RMSE against the horizon ratio, one line
/// per method, methods ordered by their mean RMSE over both groups (best first).
fn drone_lookahead_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    out: &DroneOutput,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let title = "Look-ahead prediction of the pilots' commands (drone landing)";
    let sub = "command RMSE (sticks) after a burn-in, both as ratios of a landing's length; M multi-task, R Reptile; S SMCD, N none, G GD";
    let root = titled(&root, title, Some(sub))?;
    let (w, _) = root.dim_in_pixel();
    let (plots, legend) = root.split_horizontally(w.saturating_sub(190));
    let (bs, hs) = out.axes();
    let methods = out.methods();
    let mut order: Vec<(f64, String)> = methods
        .iter()
        .map(|m| {
            let v: Vec<f64> = out
                .lookahead
                .iter()
                .filter(|r| &r.method == m)
                .map(|r| r.rmse)
                .collect();
            (v.iter().sum::<f64>() / v.len().max(1) as f64, m.clone())
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let order: Vec<String> = order.into_iter().map(|(_, m)| m).collect();
    let finite = || {
        out.lookahead
            .iter()
            .map(|r| r.rmse)
            .filter(|v| v.is_finite())
    };
    let lo = finite().fold(f64::INFINITY, f64::min);
    let hi = finite().fold(0.0f64, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        let pad = 0.08 * (hi - lo);
        ((lo - pad).max(0.0), hi + pad)
    } else {
        (0.0, hi.max(1e-3) * 1.1)
    };
    let x_hi = hs.len().saturating_sub(1) as f64;
    let h_label = |v: &f64| {
        let i = v.round();
        if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < hs.len() {
            tick(&hs[i as usize])
        } else {
            String::new()
        }
    };
    let rows = plots.split_evenly((OperatorGroup::ALL.len(), bs.len().max(1)));
    for (gi, group) in OperatorGroup::ALL.iter().enumerate() {
        for (bi, &b) in bs.iter().enumerate() {
            let area = &rows[gi * bs.len() + bi];
            let n = out
                .lookahead
                .iter()
                .find(|r| r.operators == *group)
                .map_or(0, |r| r.n_trajectories);
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("{} operators ({n}), burn-in {}", group.name(), tick(&b)),
                    (FAMILY, 22),
                )
                .margin(12)
                .x_label_area_size(50)
                .y_label_area_size(75)
                .build_cartesian_2d(-0.4..(x_hi + 0.4), lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("horizon ratio")
                .y_desc("RMSE (sticks)")
                .axis_desc_style((FAMILY, 19))
                .label_style((FAMILY, 16))
                .x_labels(hs.len() + 1)
                .x_label_formatter(&h_label)
                .y_labels(8)
                .y_label_formatter(&tick)
                .light_line_style(RGBColor(245, 245, 245))
                .bold_line_style(RGBColor(215, 215, 215))
                .draw()
                .map_err(err)?;
            for m in &order {
                let i = methods.iter().position(|x| x == m).unwrap_or(0);
                let pts: Vec<(f64, f64)> = hs
                    .iter()
                    .enumerate()
                    .filter_map(|(j, &h)| out.cell(m, *group, b, h).map(|c| (j as f64, c.rmse)))
                    .collect();
                draw_line(&mut chart, pts, look(m, i), true)?;
            }
        }
    }
    let entries: Vec<(String, Look)> = order
        .iter()
        .map(|m| {
            let i = methods.iter().position(|x| x == m).unwrap_or(0);
            (m.clone(), look(m, i))
        })
        .collect();
    legend_column(&legend, "best first", &entries)?;
    root.present().map_err(err)?;
    Ok(())
}

/// The interpretation of `smcd drone run`: one row of panels per operator group, one
/// panel per label; per burn-in ratio, bars of the mask vote's accuracy beside the same
/// vote on the end-of-burn-in states and chance (the majority class rate).
fn drone_interpret_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    out: &DroneOutput,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let k = out.config.study.interpret.k;
    let title = "What the masks know about the pilots (drone landing)";
    let sub = format!(
        "accuracy of a vote of the {k} nearest inferred masks among all other landings, beside the same vote on the states at the end of the burn-in and chance (majority class)"
    );
    let root = titled(&root, title, Some(&sub))?;
    let (w, _) = root.dim_in_pixel();
    let (plots, legend) = root.split_horizontally(w.saturating_sub(210));
    let ratios = out.interpret_ratios();
    let bars = [
        ("masks", RGBColor(31, 119, 180)),
        ("states", RGBColor(150, 150, 150)),
        ("chance", RGBColor(220, 220, 220)),
    ];
    let x_hi = ratios.len() as f64;
    let r_label = |v: &f64| {
        let i = (v - 0.5).round();
        if (v - 0.5 - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < ratios.len() {
            tick(&ratios[i as usize])
        } else {
            String::new()
        }
    };
    let panels = plots.split_evenly((OperatorGroup::ALL.len(), Label::ALL.len()));
    for (gi, group) in OperatorGroup::ALL.iter().enumerate() {
        for (li, label) in Label::ALL.iter().enumerate() {
            let area = &panels[gi * Label::ALL.len() + li];
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("{}, {} operators", label.name(), group.name()),
                    (FAMILY, 22),
                )
                .margin(12)
                .x_label_area_size(50)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..x_hi, 0.0..1.0)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("burn-in ratio")
                .y_desc("accuracy")
                .axis_desc_style((FAMILY, 19))
                .label_style((FAMILY, 16))
                .x_labels(2 * ratios.len() + 1)
                .x_label_formatter(&r_label)
                .y_labels(6)
                .y_label_formatter(&tick)
                .disable_x_mesh()
                .light_line_style(RGBColor(245, 245, 245))
                .bold_line_style(RGBColor(215, 215, 215))
                .draw()
                .map_err(err)?;
            for (ri, &b) in ratios.iter().enumerate() {
                let Some(row) = out.interpret_row(*label, *group, b) else {
                    continue;
                };
                let values = [row.accuracy, row.state_baseline, row.chance];
                for (bi, (&v, (_, color))) in values.iter().zip(&bars).enumerate() {
                    let x0 = ri as f64 + 0.12 + 0.26 * bi as f64;
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(x0, 0.0), (x0 + 0.24, v)],
                            color.filled(),
                        )))
                        .map_err(err)?;
                }
            }
        }
    }
    let text =
        |size| TextStyle::from((FAMILY, size).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    legend
        .draw(&Text::new("bars".to_string(), (10, 90), text(20)))
        .map_err(err)?;
    for (i, (name, color)) in bars.iter().enumerate() {
        let y = 126 + 32 * i as i32;
        legend
            .draw(&Rectangle::new([(12, y - 9), (44, y + 9)], color.filled()))
            .map_err(err)?;
        legend
            .draw(&Text::new(name.to_string(), (54, y), text(20)))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The top-k accuracy of `smcd interpret`: accuracy against `k`, one line per latent
/// width, chance dashed.
fn link_masks_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    out: &InterpretOutput,
) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let n = out.config.study.n_arms;
    let title = "What the two-link arm's masks know about its link lengths";
    let sub = format!(
        "share of {n} held-out arms whose nearest arm in link-length space is among their k nearest in mask space"
    );
    let root = titled(&root, title, Some(&sub))?;
    let (w, _) = root.dim_in_pixel();
    let (plot, legend) = root.split_horizontally(w.saturating_sub(200));
    let k_max = out.results.iter().map(|r| r.k).max().unwrap_or(1) as f64;
    let mut chart = ChartBuilder::on(&plot)
        .margin(18)
        .x_label_area_size(55)
        .y_label_area_size(70)
        .build_cartesian_2d(0.5..(k_max + 0.5), 0.0..1.0)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("k")
        .y_desc("top-k accuracy")
        .axis_desc_style((FAMILY, 20))
        .label_style((FAMILY, 17))
        .x_labels(k_max as usize + 1)
        .x_label_formatter(&|v| {
            if (v - v.round()).abs() < 1e-6 && *v >= 1.0 {
                format!("{}", v.round() as usize)
            } else {
                String::new()
            }
        })
        .y_labels(11)
        .y_label_formatter(&tick)
        .light_line_style(RGBColor(245, 245, 245))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err)?;
    const COLORS: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    let mut entries = Vec::new();
    for (i, latent) in out.latents().into_iter().enumerate() {
        let lk = Look {
            color: COLORS[i % COLORS.len()],
            dashed: false,
        };
        let pts = out
            .series(latent)
            .iter()
            .map(|r| (r.k as f64, r.accuracy))
            .collect();
        draw_line(&mut chart, pts, lk, true)?;
        entries.push((format!("latent {latent}"), lk));
    }
    if let Some(&l) = out.latents().first() {
        let lk = Look {
            color: RGBColor(0, 0, 0),
            dashed: true,
        };
        let pts = out
            .series(l)
            .iter()
            .map(|r| (r.k as f64, r.chance))
            .collect();
        draw_line(&mut chart, pts, lk, false)?;
        entries.push(("chance".to_string(), lk));
    }
    legend_column(&legend, "mask width", &entries)?;
    root.present().map_err(err)?;
    Ok(())
}

/// The drone look-ahead figure as `<stem>.svg` / `<stem>.png`.
pub fn save_drone_lookahead(
    out: &DroneOutput,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Vec<PathBuf>> {
    let (bs, _) = out.axes();
    let w = (460 * bs.len().max(1) as u32).max(1300) + 220;
    save_figure(Figure::DroneLookahead(out), stem, formats, (w, 1150))
}

/// The drone interpretation figure as `<stem>.svg` / `<stem>.png`.
pub fn save_drone_interpret(
    out: &DroneOutput,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Vec<PathBuf>> {
    save_figure(Figure::DroneInterpret(out), stem, formats, (2100, 1100))
}

/// The A.5 top-k figure as `<stem>.svg` / `<stem>.png`.
pub fn save_link_masks(
    out: &InterpretOutput,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Vec<PathBuf>> {
    save_figure(Figure::LinkMasks(out), stem, formats, (1400, 900))
}

// ---- The crippled-leg experiment (appendix C) ----

/// The colour of an adaptation, as in every figure (SMCD blue, none orange, GD green).
fn adaptation_color(a: Adaptation) -> RGBColor {
    match a {
        Adaptation::Smcd => RGBColor(31, 119, 180),
        Adaptation::None => RGBColor(255, 127, 14),
        Adaptation::Gd => RGBColor(44, 160, 44),
    }
}

/// Steps of the moving average of the reward-over-time panels.
const REWARD_SMOOTHING_STEPS: usize = 10;

/// The figure of `smcd ant run`: the mean return of each planner × adaptation as grouped
/// bars with ±1σ error bars, intact and crippled side by side (the layout of the
/// appendix's Fig. 11); below, the crippled setting's reward over time per planner.
fn ant_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    out: &smcd_sim::ant::ExperimentResult,
) -> Result<()> {
    use smcd_sim::ant::Setting;
    root.fill(&WHITE).map_err(err)?;
    let c = &out.config;
    let sub = format!(
        "{} episodes of {} steps per cell, planning horizon {}; bars: mean return ± 1σ over episodes",
        c.episodes, c.steps, c.horizon
    );
    let root = titled(
        &root,
        "Quadruped with a crippled leg: return by planner and adaptation",
        Some(&sub),
    )?;
    let (w, h) = root.dim_in_pixel();
    let (plots, legend) = root.split_horizontally(w.saturating_sub(200));
    let (top, bottom) = plots.split_vertically(h * 55 / 100);
    let lo = out
        .results
        .iter()
        .map(|r| r.return_mean - r.return_std)
        .fold(0.0f64, f64::min);
    let hi = out
        .results
        .iter()
        .map(|r| r.return_mean + r.return_std)
        .fold(1.0f64, f64::max);
    let pad = 0.05 * (hi - lo);
    let planners = &c.planners;
    let adapts = &c.adaptations;
    let label = |v: &f64| {
        let i = (v - 0.5).round();
        if (v - 0.5 - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < planners.len() {
            planners[i as usize].name().to_uppercase()
        } else {
            String::new()
        }
    };
    let halves = top.split_evenly((1, c.settings.len().max(1)));
    for (area, &setting) in halves.iter().zip(&c.settings) {
        let caption = match setting {
            Setting::Intact => "all legs working",
            Setting::Crippled => "one leg crippled (random per episode)",
        };
        let mut chart = ChartBuilder::on(area)
            .caption(caption, (FAMILY, 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..planners.len() as f64, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .y_desc("return")
            .axis_desc_style((FAMILY, 19))
            .label_style((FAMILY, 17))
            .x_labels(2 * planners.len() + 1)
            .x_label_formatter(&label)
            .y_label_formatter(&tick)
            .disable_x_mesh()
            .light_line_style(RGBColor(245, 245, 245))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()
            .map_err(err)?;
        let width = 0.8 / adapts.len().max(1) as f64;
        for (pi, &planner) in planners.iter().enumerate() {
            for (ai, &adapt) in adapts.iter().enumerate() {
                let Some(r) = out.cell(planner, adapt, setting) else {
                    continue;
                };
                let x0 = pi as f64 + 0.1 + width * ai as f64;
                let color = adaptation_color(adapt);
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x0 + 0.01, 0.0), (x0 + width - 0.01, r.return_mean)],
                        color.filled(),
                    )))
                    .map_err(err)?;
                let xm = x0 + width / 2.0;
                let (a, b) = (r.return_mean - r.return_std, r.return_mean + r.return_std);
                let ink = BLACK.stroke_width(2);
                chart
                    .draw_series([
                        PathElement::new(vec![(xm, a), (xm, b)], ink),
                        PathElement::new(vec![(xm - width / 5.0, a), (xm + width / 5.0, a)], ink),
                        PathElement::new(vec![(xm - width / 5.0, b), (xm + width / 5.0, b)], ink),
                    ])
                    .map_err(err)?;
            }
        }
    }
    let panels = bottom.split_evenly((1, planners.len().max(1)));
    let smooth = |xs: &[f64]| -> Vec<(f64, f64)> {
        (0..xs.len())
            .map(|t| {
                let from = (t + 1).saturating_sub(REWARD_SMOOTHING_STEPS);
                let win = &xs[from..=t];
                (t as f64, win.iter().sum::<f64>() / win.len() as f64)
            })
            .collect()
    };
    let crippled: Vec<_> = out
        .results
        .iter()
        .filter(|r| r.setting == Setting::Crippled)
        .collect();
    let (y_lo, y_hi) = crippled
        .iter()
        .flat_map(|r| smooth(&r.reward_per_step))
        .fold((0.0f64, 0.1f64), |(a, b), (_, y)| (a.min(y), b.max(y)));
    for (area, &planner) in panels.iter().zip(planners) {
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "{}, crippled: reward per step",
                    planner.name().to_uppercase()
                ),
                (FAMILY, 20),
            )
            .margin(12)
            .x_label_area_size(46)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..c.steps.max(2) as f64 - 1.0, y_lo..y_hi * 1.05)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(format!(
                "control step (mean of the last {REWARD_SMOOTHING_STEPS})"
            ))
            .y_desc("reward")
            .axis_desc_style((FAMILY, 17))
            .label_style((FAMILY, 15))
            .x_label_formatter(&|v: &f64| format!("{v:.0}"))
            .y_label_formatter(&tick)
            .light_line_style(RGBColor(245, 245, 245))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()
            .map_err(err)?;
        for r in crippled.iter().filter(|r| r.planner == planner) {
            let look = Look {
                color: adaptation_color(r.adaptation),
                dashed: false,
            };
            draw_line(&mut chart, smooth(&r.reward_per_step), look, false)?;
        }
    }
    let entries: Vec<(String, Look)> = adapts
        .iter()
        .map(|&a| {
            (
                a.label(smcd_sim::methods::LabelStyle::Long).to_string(),
                Look {
                    color: adaptation_color(a),
                    dashed: false,
                },
            )
        })
        .collect();
    legend_column(&legend, "adaptation", &entries)?;
    root.present().map_err(err)?;
    Ok(())
}

/// The figure of `smcd ant run` as `<stem>.svg` / `<stem>.png`.
pub fn save_ant(
    out: &smcd_sim::ant::ExperimentResult,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Vec<PathBuf>> {
    save_figure(Figure::Ant(out), stem, formats, (2000, 1300))
}

/// A metric name as part of a file name: ASCII letters, digits, `-`, `_` and `.` kept,
/// anything else `_` (`mean_error_m/M+SMCD` → `mean_error_m_M_SMCD`).
pub fn file_safe(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// One heat-map: a metric's means over the values of `x` (columns) and `y` (rows).
#[derive(Debug, Clone)]
struct HeatPanel {
    x: &'static str,
    x_labels: Vec<String>,
    y: &'static str,
    y_labels: Vec<String>,
    /// `mean[row][column]`.
    mean: Vec<Vec<Option<f64>>>,
}

/// The heat-maps of one metric of a sweep, on one colour scale.
#[derive(Debug, Clone)]
struct Heatmaps {
    title: String,
    subtitle: String,
    panels: Vec<HeatPanel>,
    lo: f64,
    hi: f64,
    log: bool,
}

impl Heatmaps {
    /// Where `v` lies on the colour scale, in [0, 1].
    fn position(&self, v: f64) -> f64 {
        let t = if self.log {
            (v.ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        };
        if t.is_finite() {
            t.clamp(0.0, 1.0)
        } else {
            0.5
        }
    }
}

/// Viridis (matplotlib's default colour map), from nine of its colours.
fn viridis(t: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + f * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Black or white, whichever reads on `c`.
fn ink_on(c: RGBColor) -> RGBColor {
    let luma = 0.299 * f64::from(c.0) + 0.587 * f64::from(c.1) + 0.114 * f64::from(c.2);
    if luma > 140.0 { BLACK } else { WHITE }
}

/// A value as a cell label: three significant digits.
fn short(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-3..1e4).contains(&a) {
        return format!("{v:.2e}");
    }
    tick(&v)
}

fn heat_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    maps: &Heatmaps,
    panel: &HeatPanel,
) -> Result<()> {
    let (nx, ny) = (panel.x_labels.len(), panel.y_labels.len());
    let label = |labels: &[String]| {
        let labels = labels.to_vec();
        move |v: &f64| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                labels[i as usize].clone()
            } else {
                String::new()
            }
        }
    };
    let (xl, yl) = (label(&panel.x_labels), label(&panel.y_labels));
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{} × {}", panel.y, panel.x), (FAMILY, 22))
        .margin(14)
        .x_label_area_size(55)
        .y_label_area_size(90)
        .build_cartesian_2d(-0.5..(nx as f64 - 0.5), -0.5..(ny as f64 - 0.5))
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(panel.x)
        .y_desc(panel.y)
        .x_labels(2 * nx + 1)
        .y_labels(2 * ny + 1)
        .x_label_formatter(&xl)
        .y_label_formatter(&yl)
        .axis_desc_style((FAMILY, 20))
        .label_style((FAMILY, 17))
        .draw()
        .map_err(err)?;
    let font = if nx * ny > 36 { 13 } else { 17 };
    for (j, row) in panel.mean.iter().enumerate() {
        for (i, v) in row.iter().enumerate() {
            let (x, y) = (i as f64, j as f64);
            let (fill, text) = match v {
                Some(v) => (viridis(maps.position(*v)), short(*v)),
                None => (RGBColor(225, 225, 225), "–".to_string()),
            };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                    fill.filled(),
                )))
                .map_err(err)?;
            let ink = ink_on(fill);
            let style = TextStyle::from((FAMILY, font).into_font())
                .color(&ink)
                .pos(Pos::new(HPos::Center, VPos::Center));
            chart
                .draw_series(std::iter::once(Text::new(text, (x, y), style)))
                .map_err(err)?;
        }
    }
    Ok(())
}

/// The colour bar: the scale from `lo` (bottom) to `hi` (top) with five labels.
fn colour_bar<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, maps: &Heatmaps) -> Result<()> {
    let (_, h) = area.dim_in_pixel();
    let (top, bottom) = (60i32, h as i32 - 70);
    let (x0, x1) = (20i32, 50i32);
    let steps = 120;
    for s in 0..steps {
        let t0 = s as f64 / steps as f64;
        let y = |t: f64| bottom - ((bottom - top) as f64 * t).round() as i32;
        area.draw(&Rectangle::new(
            [(x0, y(t0 + 1.0 / steps as f64)), (x1, y(t0))],
            viridis(t0 + 0.5 / steps as f64).filled(),
        ))
        .map_err(err)?;
    }
    let text =
        |size| TextStyle::from((FAMILY, size).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    for k in 0..5 {
        let t = k as f64 / 4.0;
        let v = if maps.log {
            (maps.lo.ln() + t * (maps.hi.ln() - maps.lo.ln())).exp()
        } else {
            maps.lo + t * (maps.hi - maps.lo)
        };
        let y = bottom - ((bottom - top) as f64 * t).round() as i32;
        area.draw(&PathElement::new(vec![(x1, y), (x1 + 6, y)], BLACK))
            .map_err(err)?;
        area.draw(&Text::new(short(v), (x1 + 10, y), text(17)))
            .map_err(err)?;
    }
    let scale = if maps.log {
        "log scale"
    } else {
        "linear scale"
    };
    area.draw(&Text::new(scale, (x0, bottom + 30), text(16)))
        .map_err(err)?;
    Ok(())
}

fn heatmap_figure<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, maps: &Heatmaps) -> Result<()> {
    root.fill(&WHITE).map_err(err)?;
    let root = titled(&root, &maps.title, Some(&maps.subtitle))?;
    let (w, _) = root.dim_in_pixel();
    let (plots, bar) = root.split_horizontally(w.saturating_sub(170));
    let cols = maps.panels.len().min(3);
    let rows = maps.panels.len().div_ceil(cols);
    let areas = plots.split_evenly((rows, cols));
    for (panel, area) in maps.panels.iter().zip(areas.iter()) {
        heat_panel(area, maps, panel)?;
    }
    colour_bar(&bar, maps)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Heat-maps of `metric` over each pair of `spec`'s swept parameters (those with two
/// values or more), averaged over the others, as `<stem>.svg` / `<stem>.png`; with one
/// swept parameter, a single row over its values. `None` (nothing written) when no
/// parameter is swept or no row has the metric.
pub fn save_sweep_heatmaps(
    spec: &SweepSpec,
    rows: &[SweepRow],
    metric: &str,
    stem: &Path,
    formats: &[ImageFormat],
) -> Result<Option<Vec<PathBuf>>> {
    let axes: Vec<&Axis> = spec.axes().iter().filter(|a| a.values.len() >= 2).collect();
    let labels = |a: &Axis| a.values.iter().map(ToString::to_string).collect::<Vec<_>>();
    let mut panels = Vec::new();
    if axes.len() == 1 {
        let m = marginal_means(rows, metric, axes[0]);
        panels.push(HeatPanel {
            x: axes[0].name,
            x_labels: labels(axes[0]),
            y: "mean",
            y_labels: vec![String::new()],
            mean: vec![m.mean],
        });
    }
    for (i, a) in axes.iter().enumerate() {
        for b in &axes[i + 1..] {
            let pm = pair_means(rows, metric, a, b);
            panels.push(HeatPanel {
                x: a.name,
                x_labels: labels(a),
                y: b.name,
                y_labels: labels(b),
                mean: pm.mean,
            });
        }
    }
    let values: Vec<f64> = panels
        .iter()
        .flat_map(|p| p.mean.iter().flatten().flatten().copied())
        .collect();
    if values.is_empty() {
        return Ok(None);
    }
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, hi + 0.5)
    };
    let log = lo > 0.0 && hi / lo >= 4.0;
    let doc = spec
        .protocol()
        .metrics()
        .into_iter()
        .find(|m| m.name == metric)
        .map(|m| m.doc)
        .unwrap_or_default();
    let counted = rows
        .iter()
        .filter(|r| r.result.metrics.contains_key(metric))
        .count();
    let fixed: Vec<String> = spec
        .axes()
        .iter()
        .filter(|a| a.values.len() == 1)
        .map(|a| format!("{} = {}", a.name, a.values[0]))
        .collect();
    let fixed = if fixed.is_empty() {
        String::new()
    } else {
        format!("; {}", fixed.join(", "))
    };
    let maps = Heatmaps {
        title: format!("{metric} over the {} sweep", spec.protocol()),
        subtitle: format!(
            "each cell: the mean over the other swept parameters ({counted} of {} cells, seed {}{fixed})\n{metric}: {doc}",
            rows.len(),
            spec.seed()
        ),
        panels,
        lo,
        hi,
        log,
    };
    let cols = maps.panels.len().min(3) as u32;
    let n_rows = maps.panels.len().div_ceil(3) as u32;
    let size = (cols * 600 + 170, n_rows * 520 + 110);
    save_figure(Figure::Heatmap(&maps), stem, formats, size).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_run_from_dark_to_bright_and_names_become_file_safe() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(ink_on(viridis(0.0)), WHITE);
        assert_eq!(ink_on(viridis(1.0)), BLACK);
        assert_eq!(file_safe("mean_error_m/M+SMCD"), "mean_error_m_M_SMCD");
        assert_eq!(short(0.000_012_34), "1.23e-5");
        assert_eq!(short(0.0523), "0.0523");
    }

    #[test]
    fn ticks_have_three_significant_digits() {
        assert_eq!(tick(&0.7000000000000001), "0.7");
        assert_eq!(tick(&0.0), "0");
        assert_eq!(tick(&1.5), "1.5");
        assert_eq!(tick(&0.012345), "0.0123");
        assert_eq!(tick(&250.0), "250");
    }

    #[test]
    fn looks_follow_model_and_adaptation() {
        assert!(!look("M+SMCD", 0).dashed && look("R+S", 0).dashed);
        assert_eq!(look("M+S", 0).color, look("R+SMCD", 0).color);
        assert_ne!(look("M+N", 0).color, look("M+G", 0).color);
        assert!(look("Oracle+PF", 0).dashed && !look("Oracle", 0).dashed);
        assert_eq!(look("LV+N", 0).color, look("LV+N", 1).color);
        assert!(!look("LV+N", 0).dashed);
        assert_ne!(look("LV+N", 0).color, look("other", 0).color);
        assert_ne!(look("other", 0).color, look("other", 1).color);
    }
}
