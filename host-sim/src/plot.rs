//! PNG figures in the manner of the paper's Figures 3-7, drawn with plotters and an embedded
//! font (DejaVu Sans), so they render the same on any machine.

use std::error::Error;
use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::scenario::Scenario;
use crate::trace::Trace;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const SHADE: RGBColor = RGBColor(255, 225, 200);
const COLORS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

type Res = Result<(), Box<dyn Error>>;

/// The figures written by [`write_all`], by file name.
pub const FIGURES: [&str; 6] = [
    "fig3_tracking.png",
    "fig4_error.png",
    "fig5_torque.png",
    "fig6_h_hat.png",
    "fig7_lambda_hat.png",
    "fig8_isolation.png",
];

/// One drive's span on the isolation timeline.
struct Span {
    drive: usize,
    from_s: f64,
    to_s: f64,
    /// Flagged (with its last name), or out of control (with its health).
    flagged: bool,
    label: String,
}

/// The timeline of joint `i`'s drives: flagged from a Flagged event to its Cleared (named as
/// the last naming said), out of control while the cycle's health was not Ok or Settling.
fn spans(run: &crate::RunResult, i: usize, t_end: f64) -> Vec<Span> {
    use cycle::{DriveHealth, IsolationEvent};
    let mut out: Vec<Span> = Vec::new();
    let mut open: std::collections::BTreeMap<usize, usize> = Default::default();
    for &(t, ji, j, e) in &run.isolation_events {
        if ji != i {
            continue;
        }
        match e {
            IsolationEvent::Flagged(k) => {
                open.insert(j, out.len());
                out.push(Span {
                    drive: j,
                    from_s: t,
                    to_s: t_end,
                    flagged: true,
                    label: k.to_string(),
                });
            }
            IsolationEvent::Reclassified(k) => {
                if let Some(&n) = open.get(&j) {
                    out[n].label = k.to_string();
                }
            }
            IsolationEvent::Cleared => {
                if let Some(n) = open.remove(&j) {
                    out[n].to_s = t;
                }
            }
        }
    }
    let mut out_since: std::collections::BTreeMap<usize, (f64, DriveHealth)> = Default::default();
    for &(t, ji, j, h) in &run.health_events {
        if ji != i || t <= 0.0 {
            continue;
        }
        let usable = matches!(h, DriveHealth::Ok | DriveHealth::Settling);
        match (out_since.get(&j).copied(), usable) {
            (None, false) => {
                out_since.insert(j, (t, h));
            }
            (Some((from_s, h0)), true) => {
                out_since.remove(&j);
                out.push(Span {
                    drive: j,
                    from_s,
                    to_s: t,
                    flagged: false,
                    label: format!("{h0:?}"),
                });
            }
            _ => {}
        }
    }
    for (j, (from_s, h0)) in out_since {
        out.push(Span {
            drive: j,
            from_s,
            to_s: t_end,
            flagged: false,
            label: format!("{h0:?}"),
        });
    }
    out
}

/// The timeline panel of one joint: a band per drive, red while flagged, grey while out of
/// control, each span named.
fn timeline(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    drives: usize,
    spans: &[Span],
    windows: &[(f64, f64)],
    t_range: (f64, f64),
) -> Res {
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(t_range.0..t_range.1, -0.5..drives as f64 - 0.5)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("drive")
        .y_labels(drives)
        .y_label_formatter(&|y| {
            let k = y.round();
            if (y - k).abs() < 1e-6 && k >= 0.0 {
                format!("{}", k as usize + 1)
            } else {
                String::new()
            }
        })
        .label_style(("sans-serif", 13))
        .draw()?;
    chart.draw_series(windows.iter().map(|(a, b)| {
        Rectangle::new(
            [
                (a.max(t_range.0), -0.5),
                (b.min(t_range.1), drives as f64 - 0.5),
            ],
            SHADE.filled(),
        )
    }))?;
    for sp in spans {
        let y = sp.drive as f64;
        let color = if sp.flagged {
            RGBColor(214, 39, 40)
        } else {
            RGBColor(120, 120, 120)
        };
        chart.draw_series(std::iter::once(Rectangle::new(
            [
                (sp.from_s, y - 0.25),
                (sp.to_s.max(sp.from_s + 1e-3), y + 0.25),
            ],
            color.mix(0.8).filled(),
        )))?;
        chart.draw_series(std::iter::once(Text::new(
            format!("{} from {:.3} s", sp.label, sp.from_s),
            (sp.from_s, y + 0.45),
            ("sans-serif", 13).into_font(),
        )))?;
    }
    Ok(())
}

struct Line<'a> {
    label: String,
    col: usize,
    color: RGBColor,
    dashed: bool,
    trace: &'a Trace,
}

fn range(lines: &[Line<'_>], t_from: f64) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for l in lines {
        for r in l.trace.iter_rows().filter(|r| r[0] >= t_from) {
            let v = r[l.col];
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-6);
    (lo - pad, hi + pad)
}

#[allow(clippy::too_many_arguments)]
fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_desc: &str,
    lines: &[Line<'_>],
    windows: &[(f64, f64)],
    t_range: (f64, f64),
    y_range: Option<(f64, f64)>,
) -> Res {
    let (y0, y1) = y_range.unwrap_or_else(|| range(lines, t_range.0));
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(64)
        .build_cartesian_2d(t_range.0..t_range.1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .label_style(("sans-serif", 13))
        .draw()?;
    chart.draw_series(windows.iter().map(|(a, b)| {
        Rectangle::new(
            [(a.max(t_range.0), y0), (b.min(t_range.1), y1)],
            SHADE.filled(),
        )
    }))?;
    for l in lines {
        let pts = l
            .trace
            .iter_rows()
            .filter(|r| r[0] >= t_range.0 && r[0] <= t_range.1)
            .map(|r| (r[0], r[l.col]));
        let color = l.color;
        let style = ShapeStyle {
            color: color.to_rgba(),
            filled: false,
            stroke_width: 2,
        };
        // Dashed series stay visible where they coincide with a solid one (two healthy drives
        // get the same command; the reference under a tracking position).
        let s = if l.dashed {
            let pts: Vec<(f64, f64)> = pts.collect();
            chart.draw_series(DashedLineSeries::new(pts, 6, 6, style))?
        } else {
            chart.draw_series(LineSeries::new(pts, style))?
        };
        s.label(l.label.clone()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
        });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Joint i's torque and what each of its drives delivered (drives after the first dashed: two
/// healthy drives deliver the same).
fn torque_lines(tr: &Trace, i: usize) -> Vec<Line<'_>> {
    let mut lines = vec![Line {
        label: format!("tau{} joint", i + 1),
        col: tr.joint(i).joint(),
        color: BLACK,
        dashed: false,
        trace: tr,
    }];
    lines.extend((0..tr.drives()).map(|j| Line {
        label: format!("drive {}.{}", i + 1, j + 1),
        col: tr.drive_col(i, j),
        color: COLORS[j % 4],
        dashed: j > 0,
        trace: tr,
    }));
    lines
}

/// Writes the figures of [`FIGURES`] into `dir`.
///
/// # Errors
/// Font registration, drawing or file errors.
pub fn write_all(dir: &Path, s: &Scenario, run: &crate::RunResult, label: &str) -> Res {
    let tr = &run.trace;
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| "embedded font is invalid")?;
    let t_end = tr
        .row(tr.rows().saturating_sub(1))
        .first()
        .copied()
        .unwrap_or(1.0)
        .max(1e-3);
    let t_all = (0.0, t_end);
    let windows: Vec<(f64, f64)> = s
        .faults
        .iter()
        .map(|f| (f.start_s, f.end_s.unwrap_or(t_end)))
        .collect();
    let joints = tr.joints();
    let line = |label: String, col: usize, color: RGBColor, dashed: bool| Line {
        label,
        col,
        color,
        dashed,
        trace: tr,
    };
    // Drawn under temporary names, renamed once all are done: a kill leaves the old figures.
    let paths: Vec<_> = FIGURES
        .iter()
        .map(|f| crate::partial(&dir.join(f)))
        .collect();
    let size = (1100, 360 * joints as u32);

    // Fig. 3: tracking.
    let root = BitMapBackend::new(&paths[0], size).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((joints, 1));
    for (i, a) in areas.iter().enumerate() {
        let c = tr.joint(i);
        let lines = [
            line(format!("q{}", i + 1), c.q(), COLORS[0], false),
            line(format!("q_d{}", i + 1), c.qd(), COLORS[1], true),
        ];
        panel(
            a,
            &format!("Joint {}: position and reference ({label})", i + 1),
            "rad",
            &lines,
            &windows,
            t_all,
            None,
        )?;
    }
    root.present()?;

    // Fig. 4: errors inside the prescribed bounds; right column zoomed after the transient.
    let root = BitMapBackend::new(&paths[1], size).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((joints, 2));
    for i in 0..joints {
        let c = tr.joint(i);
        let lines = [
            line(format!("e{}", i + 1), c.e(), COLORS[0], false),
            line("xi_1 (lower)".into(), c.lo(), COLORS[1], true),
            line("xi_2 (upper)".into(), c.hi(), COLORS[2], true),
        ];
        let b = &s.controller.joints[i].bounds;
        panel(
            &areas[2 * i],
            &format!("Joint {}: error and bounds", i + 1),
            "rad",
            &lines,
            &windows,
            t_all,
            None,
        )?;
        let zoom_from = (t_end * 0.1).min(2.0);
        let span = 1.3 * b.rho_inf_lo_rad.max(b.rho_inf_hi_rad);
        panel(
            &areas[2 * i + 1],
            &format!("Joint {}: zoom, t >= {zoom_from:.1} s", i + 1),
            "rad",
            &lines,
            &windows,
            (zoom_from, t_end),
            Some((-span, span)),
        )?;
    }
    root.present()?;

    // Fig. 5: joint torque and what each drive delivered.
    let root = BitMapBackend::new(&paths[2], size).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((joints, 1));
    for (i, a) in areas.iter().enumerate() {
        let lines = torque_lines(tr, i);
        panel(
            a,
            &format!("Joint {}: torques (shaded: faults)", i + 1),
            "Nm",
            &lines,
            &windows,
            t_all,
            None,
        )?;
    }
    root.present()?;

    // Figs. 6, 7: adaptive estimates.
    for (path, title, get) in [
        (&paths[3], "h_hat (stuck-torque estimate)", 0usize),
        (&paths[4], "lambda_hat (fault-compensating gain)", 1usize),
    ] {
        let root = BitMapBackend::new(path, (1100, 420)).into_drawing_area();
        root.fill(&WHITE)?;
        let lines: Vec<Line<'_>> = (0..joints)
            .map(|i| {
                let c = tr.joint(i);
                let col = if get == 0 { c.h_hat() } else { c.lambda_hat() };
                line(format!("joint {}", i + 1), col, COLORS[i % 4], false)
            })
            .collect();
        panel(
            &root,
            &format!("{title} ({label})"),
            if get == 0 { "Nm" } else { "-" },
            &lines,
            &windows,
            t_all,
            None,
        )?;
        root.present()?;
    }
    // Fig. 8: which drive failed, beside the error (zoomed after the transient) and the torques.
    let root = BitMapBackend::new(&paths[5], (1100, 620 * joints as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let rows = root.split_evenly((joints, 1));
    for (i, row) in rows.iter().enumerate() {
        let c = tr.joint(i);
        let (top, rest) = row.split_vertically(230);
        let (mid, bottom) = rest.split_vertically(230);
        let b = &s.controller.joints[i].bounds;
        let zoom_from = (t_end * 0.1).min(2.0);
        let span = 1.3 * b.rho_inf_lo_rad.max(b.rho_inf_hi_rad);
        panel(
            &top,
            &format!(
                "Joint {}: error (re-allocation {})",
                i + 1,
                if s.isolation.reallocate { "on" } else { "off" }
            ),
            "rad",
            &[
                line(format!("e{}", i + 1), c.e(), COLORS[0], false),
                line("xi_1".into(), c.lo(), COLORS[1], true),
                line("xi_2".into(), c.hi(), COLORS[2], true),
            ],
            &windows,
            (zoom_from, t_end),
            Some((-span, span)),
        )?;
        let lines = torque_lines(tr, i);
        panel(
            &mid,
            &format!("Joint {}: torques delivered", i + 1),
            "Nm",
            &lines,
            &windows,
            (zoom_from, t_end),
            None,
        )?;
        timeline(
            &bottom,
            &format!(
                "Joint {}: drives flagged by their torque monitors (red), out of control (grey)",
                i + 1
            ),
            tr.drives(),
            &spans(run, i, t_end),
            &windows,
            (zoom_from, t_end),
        )?;
    }
    root.present()?;

    for (tmp, f) in paths.iter().zip(FIGURES) {
        std::fs::rename(tmp, dir.join(f))?;
    }
    Ok(())
}

/// Draws a campaign's heat map into `path`: one cell per (x, y) value, coloured by the worst
/// margin there (green inside, the deeper the safer; red outside), the margin written in it, and
/// an X where any case failed (grey: only invalid cases).
///
/// # Errors
/// Drawing or writing the file.
pub fn heatmap(path: &Path, title: &str, g: &crate::campaign::HeatGrid) -> Res {
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| "embedded font is invalid")?;
    let (nx, ny) = (g.xs.len().max(1), g.ys.len().max(1));
    let (cw, ch) = (90i32, 36i32);
    let (left, top, bottom) = (150i32, 50i32, 70i32);
    let w = (left + cw * nx as i32 + 20) as u32;
    let h = (top + ch * ny as i32 + bottom) as u32;
    let root = BitMapBackend::new(path, (w.max(420), h)).into_drawing_area();
    root.fill(&WHITE)?;
    let font = |size| ("sans-serif", size).into_font();
    root.draw(&Text::new(title.to_string(), (10, 12), font(16)))?;
    let best = g
        .cells
        .iter()
        .flatten()
        .filter_map(|c| c.worst_margin_rad)
        .fold(0.0f64, f64::max)
        .max(1e-9);
    for (yi, row) in g.cells.iter().enumerate() {
        // The first y value at the bottom, as on a plot.
        let y0 = top + ch * (ny - 1 - yi) as i32;
        for (xi, c) in row.iter().enumerate() {
            let x0 = left + cw * xi as i32;
            let color = match c.worst_margin_rad {
                None => RGBColor(200, 200, 200),
                Some(m) if m <= 0.0 || c.failed > 0 => RGBColor(220, 60, 50),
                Some(m) => {
                    let f = (m / best).clamp(0.0, 1.0);
                    RGBColor(
                        (235.0 - 180.0 * f) as u8,
                        (245.0 - 60.0 * f) as u8,
                        (235.0 - 180.0 * f) as u8,
                    )
                }
            };
            root.draw(&Rectangle::new(
                [(x0, y0), (x0 + cw - 2, y0 + ch - 2)],
                color.filled(),
            ))?;
            let label = match c.worst_margin_rad {
                None => "invalid".to_string(),
                Some(m) => format!("{m:.4}{}", if c.failed > 0 { " X" } else { "" }),
            };
            root.draw(&Text::new(label, (x0 + 8, y0 + ch / 2 - 7), font(13)))?;
        }
        root.draw(&Text::new(
            g.ys.get(yi).cloned().unwrap_or_default(),
            (left - 60, y0 + ch / 2 - 7),
            font(13),
        ))?;
    }
    for (xi, x) in g.xs.iter().enumerate() {
        root.draw(&Text::new(
            x.clone(),
            (left + cw * xi as i32 + 8, top + ch * ny as i32 + 6),
            font(13),
        ))?;
    }
    root.draw(&Text::new(
        g.x.clone(),
        (left, top + ch * ny as i32 + 30),
        font(14),
    ))?;
    root.draw(&Text::new(g.y.clone(), (6, top - 20), font(14)))?;
    root.present()?;
    Ok(())
}
