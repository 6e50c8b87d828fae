//! Minimal SVG line charts for `chs bench --plot` (no plotting dependency: a chart is a
//! few dozen lines of SVG).

use crate::bench::SummaryRow;
use std::fmt::Write;

/// One line of a chart.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
}

const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

/// A line chart with a log2 x axis (agent counts) and a linear y axis.
pub fn line_chart(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    y_range: Option<(f64, f64)>,
) -> String {
    let xs: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .collect();
    let ys: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .collect();
    let f = Frame::fit(&xs, &ys, y_range);
    let mut s = String::new();
    f.axes(&mut s, title, x_label, y_label, &xs);
    for (k, ser) in series.iter().enumerate() {
        f.series(&mut s, k, ser);
    }
    s.push_str("</svg>\n");
    s
}

/// A chart's geometry (size and margins) and the ranges its axes show.
struct Frame {
    w: f64,
    h: f64,
    ml: f64,
    mr: f64,
    mt: f64,
    mb: f64,
    lxmin: f64,
    lxmax: f64,
    ymin: f64,
    ymax: f64,
}

impl Frame {
    /// The frame that shows every point (`y_range` fixes the y axis).
    fn fit(xs: &[f64], ys: &[f64], y_range: Option<(f64, f64)>) -> Self {
        let (xmin, xmax) = xs
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        let (ymin, ymax) = y_range.unwrap_or_else(|| {
            let (a, b) = ys
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &y| (a.min(y), b.max(y)));
            (0.0f64.min(a), if b > 0.0 { b * 1.1 } else { 1.0 })
        });
        let (lxmin, lxmax) = (lx(xmin), lx(xmax).max(lx(xmin) + 1e-9));
        Frame {
            w: 640.0,
            h: 400.0,
            ml: 60.0,
            mr: 160.0,
            mt: 40.0,
            mb: 50.0,
            lxmin,
            lxmax,
            ymin,
            ymax,
        }
    }

    fn px(&self, x: f64) -> f64 {
        self.ml + (lx(x) - self.lxmin) / (self.lxmax - self.lxmin) * (self.w - self.ml - self.mr)
    }

    fn py(&self, y: f64) -> f64 {
        let span = (self.ymax - self.ymin).max(1e-9);
        self.h - self.mb - (y - self.ymin) / span * (self.h - self.mt - self.mb)
    }

    /// The SVG's opening, the title, the axes with their grid, ticks and labels.
    fn axes(&self, s: &mut String, title: &str, x_label: &str, y_label: &str, xs: &[f64]) {
        let Frame {
            w,
            h,
            ml,
            mr,
            mt,
            mb,
            ..
        } = *self;
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/>"#
        );
        let _ = write!(
            s,
            r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
            (w - mr + ml) / 2.0,
            esc(title)
        );
        let _ = write!(
            s,
            r#"<line x1="{ml}" y1="{}" x2="{}" y2="{}" stroke="black"/><line x1="{ml}" y1="{mt}" x2="{ml}" y2="{}" stroke="black"/>"#,
            h - mb,
            w - mr,
            h - mb,
            h - mb
        );
        for i in 0..=4 {
            let y = self.ymin + (self.ymax - self.ymin) * i as f64 / 4.0;
            let _ = write!(
                s,
                r##"<line x1="{ml}" y1="{0}" x2="{1}" y2="{0}" stroke="#ddd"/><text x="{2}" y="{3}" text-anchor="end">{4:.2}</text>"##,
                self.py(y),
                w - mr,
                ml - 6.0,
                self.py(y) + 4.0,
                y
            );
        }
        let mut ticks: Vec<f64> = xs.to_vec();
        ticks.sort_by(f64::total_cmp);
        ticks.dedup();
        for x in ticks {
            let _ = write!(
                s,
                r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
                self.px(x),
                h - mb + 18.0,
                x
            );
        }
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            (w - mr + ml) / 2.0,
            h - 10.0,
            esc(x_label)
        );
        let _ = write!(
            s,
            r#"<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>"#,
            h / 2.0,
            h / 2.0,
            esc(y_label)
        );
    }

    /// Series `k`: its line, its points and its legend entry.
    fn series(&self, s: &mut String, k: usize, ser: &Series) {
        let (w, mr, mt) = (self.w, self.mr, self.mt);
        let c = COLORS[k % COLORS.len()];
        let pts: Vec<String> = ser
            .points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", self.px(x), self.py(y)))
            .collect();
        let dash = if ser.dashed {
            r#" stroke-dasharray="6 4""#
        } else {
            ""
        };
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{c}" stroke-width="2"{dash} points="{}"/>"#,
            pts.join(" ")
        );
        for &(x, y) in &ser.points {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{c}"/>"#,
                self.px(x),
                self.py(y)
            );
        }
        let ly = mt + 18.0 * k as f64;
        let _ = write!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{c}" stroke-width="2"{dash}/><text x="{}" y="{}">{}</text>"#,
            w - mr + 10.0,
            w - mr + 30.0,
            w - mr + 35.0,
            ly + 4.0,
            esc(&ser.label)
        );
    }
}

/// The x axis is log2 (agent counts double from column to column).
fn lx(x: f64) -> f64 {
    x.max(1.0).log2()
}

fn esc(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// SR and EL charts per (map, density) of a bench run, with the paper's CHS where known.
/// Returns `(file name, svg)` pairs.
pub fn bench_charts(rows: &[SummaryRow]) -> Vec<(String, String)> {
    let mut groups: Vec<(String, f64)> = Vec::new();
    for r in rows {
        if !groups.iter().any(|g| g.0 == r.map && g.1 == r.density) {
            groups.push((r.map.clone(), r.density));
        }
    }
    let mut out = Vec::new();
    for (map, density) in groups {
        let sel: Vec<&SummaryRow> = rows
            .iter()
            .filter(|r| r.map == map && r.density == density)
            .collect();
        let mut policies: Vec<String> = sel
            .iter()
            .map(|r| format!("{} ({})", r.policy, r.knowledge))
            .collect();
        policies.dedup();
        policies.sort();
        policies.dedup();
        for (metric, label) in [("sr", "success rate"), ("el", "episode length (EL)")] {
            let mut series: Vec<Series> = policies
                .iter()
                .map(|p| Series {
                    label: p.clone(),
                    points: sel
                        .iter()
                        .filter(|r| &format!("{} ({})", r.policy, r.knowledge) == p)
                        .map(|r| (r.agents as f64, if metric == "sr" { r.sr } else { r.el }))
                        .collect(),
                    dashed: false,
                })
                .collect();
            let paper: Vec<(f64, f64)> = sel
                .iter()
                .filter(|r| r.policy == sel[0].policy && r.knowledge == sel[0].knowledge)
                .filter_map(|r| {
                    r.paper.map(|p| {
                        (
                            r.agents as f64,
                            if metric == "sr" { p.chs_sr } else { p.chs_el },
                        )
                    })
                })
                .collect();
            if !paper.is_empty() {
                series.push(Series {
                    label: "paper CHS".into(),
                    points: paper,
                    dashed: true,
                });
            }
            let title = format!("{map}, density {density:.2}: {label}");
            let range = (metric == "sr").then_some((0.0, 1.0));
            let svg = line_chart(&title, "agents", label, &series, range);
            out.push((
                format!("{map}-d{:02}-{metric}.svg", (density * 100.0).round()),
                svg,
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chart_is_svg_with_every_series() {
        let s = line_chart(
            "t",
            "x",
            "y",
            &[
                Series {
                    label: "a<b".into(),
                    points: vec![(8.0, 0.5), (16.0, 1.0)],
                    dashed: false,
                },
                Series {
                    label: "paper".into(),
                    points: vec![(8.0, 0.4)],
                    dashed: true,
                },
            ],
            Some((0.0, 1.0)),
        );
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        assert_eq!(s.matches("<polyline").count(), 2);
        assert!(s.contains("a&lt;b"));
    }
}
