//! The chart drawn: a log-log scatter of speed against accuracy, failed runs apart.

use super::*;

const W: f64 = 900.0;
const LEFT: f64 = 90.0;
const RIGHT: f64 = 40.0;
/// Below the title lines: the failed methods' rows, then the plot.
const TOP: f64 = 84.0;
/// Each failed method's row above the plot, so their labels never overlap.
const FAILED_ROW: f64 = 18.0;
const PLOT_HEIGHT: f64 = 420.0;
const BOTTOM: f64 = 70.0;

/// A log10 axis over whole decades `lo..=hi` mapped to pixels `p0..p1`.
struct LogAxis {
    lo: i32,
    hi: i32,
    p0: f64,
    p1: f64,
}

impl LogAxis {
    /// The decades around `values` (positive, finite ones), at least one.
    fn around(values: impl Iterator<Item = f64>, p0: f64, p1: f64) -> Self {
        let logs: Vec<f64> = values
            .filter(|v| v.is_finite() && *v > 0.0)
            .map(f64::log10)
            .collect();
        let lo = logs.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if logs.is_empty() {
            (-3, 0)
        } else {
            (lo.floor() as i32, hi.ceil() as i32)
        };
        LogAxis {
            lo,
            hi: hi.max(lo + 1),
            p0,
            p1,
        }
    }

    fn px(&self, v: f64) -> f64 {
        let f = (v.max(1e-300).log10() - self.lo as f64) / (self.hi - self.lo) as f64;
        self.p0 + f.clamp(0.0, 1.0) * (self.p1 - self.p0)
    }
}

pub(super) fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

pub(super) fn colour(kind: &str) -> &'static str {
    match kind {
        "dfsph-cpu" => "#1f77b4",
        "dfsph-gpu" => "#2ca02c",
        _ => "#d62728",
    }
}

/// Gridlines and `10^k` labels at each decade of both axes.
fn svg_axes(out: &mut String, x: &LogAxis, y: &LogAxis) {
    let (top, bottom) = (y.p1, y.p0);
    for k in x.lo..=x.hi {
        let px = x.px(10f64.powi(k));
        *out += &format!(
            "<line x1=\"{px:.1}\" y1=\"{top:.1}\" x2=\"{px:.1}\" y2=\"{bottom:.1}\" stroke=\"#ddd\"/>\n\
             <text x=\"{px:.1}\" y=\"{:.1}\" text-anchor=\"middle\">10<tspan dy=\"-7\" font-size=\"10\">{k}</tspan></text>\n",
            bottom + 20.0
        );
    }
    for k in y.lo..=y.hi {
        let py = y.px(10f64.powi(k));
        *out += &format!(
            "<line x1=\"{:.1}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#ddd\"/>\n\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">10<tspan dy=\"-7\" font-size=\"10\">{k}</tspan></text>\n",
            x.p0,
            x.p1,
            x.p0 - 8.0,
            py + 4.0
        );
    }
    *out += &format!(
        "<rect x=\"{:.1}\" y=\"{top:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#444\"/>\n\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">wall s per simulated s (stepping only)</text>\n\
         <text transform=\"translate({:.1},{:.1}) rotate(-90)\" text-anchor=\"middle\">mean nearest distance to the reference (m)</text>\n",
        x.p0,
        x.p1 - x.p0,
        bottom - top,
        0.5 * (x.p0 + x.p1),
        bottom + 48.0,
        x.p0 - 60.0,
        0.5 * (top + bottom)
    );
}

/// A marker with its label; the label goes left of markers in the plot's right quarter
/// so it stays on the page.
fn svg_point(out: &mut String, (px, py): (f64, f64), r: &Row, filled: bool, label: &str) {
    let c = colour(r.kind);
    let fill = if filled { c } else { "white" };
    let (lx, anchor) = if px > LEFT + 0.75 * (W - RIGHT - LEFT) {
        (px - 8.0, "end")
    } else {
        (px + 8.0, "start")
    };
    *out += &format!(
        "<circle cx=\"{px:.1}\" cy=\"{py:.1}\" r=\"5\" fill=\"{fill}\" stroke=\"{c}\" stroke-width=\"2\"/>\n\
         <text x=\"{lx:.1}\" y=\"{:.1}\" text-anchor=\"{anchor}\" font-size=\"11\" fill=\"{c}\">{}</text>\n",
        py - 6.0,
        escape(label)
    );
}

pub(super) fn svg(h: &Header, rows: &[Row]) -> String {
    let (failed, ok): (Vec<&Row>, Vec<&Row>) = rows.iter().partition(|r| r.failed.is_some());
    let plot_top = TOP + FAILED_ROW * failed.len() as f64 + 10.0;
    let height = plot_top + PLOT_HEIGHT + BOTTOM;
    let x = LogAxis::around(
        rows.iter().map(|r| r.seconds_per_sim_second),
        LEFT,
        W - RIGHT,
    );
    let y = LogAxis::around(
        ok.iter().filter_map(|r| r.mean_nearest_m),
        plot_top + PLOT_HEIGHT,
        plot_top,
    );
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{height}\" \
         viewBox=\"0 0 {W} {height}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{:.1}\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">Speed against accuracy: {}</text>\n\
         <text x=\"{:.1}\" y=\"44\" text-anchor=\"middle\">{} fluid particles, {} s; adapter {}; {} CPUs</text>\n\
         <text x=\"{:.1}\" y=\"62\" text-anchor=\"middle\" fill=\"#555\">reference: CPU DFSPH dt {} s, maxError {} %, maxErrorV {} %; hollow markers above the plot failed</text>\n",
        W / 2.0,
        escape(&h.scene),
        W / 2.0,
        h.fluid_particles,
        h.seconds,
        escape(&h.adapter),
        h.cpus,
        W / 2.0,
        REFERENCE.dt,
        REFERENCE.max_error,
        REFERENCE.max_error_v
    );
    svg_axes(&mut out, &x, &y);
    for (i, r) in failed.iter().enumerate() {
        let py = TOP + FAILED_ROW * (i as f64 + 0.5);
        if i == 0 {
            out += &format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" fill=\"#555\">failed</text>\n",
                LEFT - 8.0,
                py + 4.0
            );
        }
        let frame = r.failed.as_ref().map_or(0, |f| f.frame);
        let label = format!("{}: failed at frame {frame}", r.name);
        svg_point(
            &mut out,
            (x.px(r.seconds_per_sim_second), py),
            r,
            false,
            &label,
        );
    }
    for r in ok {
        let at = (
            x.px(r.seconds_per_sim_second),
            y.px(r.mean_nearest_m.unwrap_or(f64::NAN)),
        );
        svg_point(&mut out, at, r, true, &r.name);
    }
    out + "</svg>\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_axes_span_whole_decades() {
        let a = LogAxis::around([0.03, 2.0].into_iter(), 0.0, 300.0);
        assert_eq!((a.lo, a.hi), (-2, 1));
        assert_eq!(a.px(0.1), 100.0);
        let one = LogAxis::around([1.0].into_iter(), 0.0, 1.0);
        assert_eq!((one.lo, one.hi), (0, 1));
    }
}
