//! Learned epipolar curves: the valley of a GPCA positional score, traced by marching squares
//! over the key token grid.

use chi_model::config::ScoreForm;

/// A line segment, two points.
pub type Segment = [[f64; 2]; 2];

/// The zero set of `f` on `[x0, x1] x [y0, y1]` sampled every `step`, as segments (marching
/// squares; saddle cells are resolved by the value at the cell centre).
pub fn marching_zero_set(
    f: impl Fn(f64, f64) -> f64,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    step: f64,
) -> Vec<Segment> {
    if step.is_nan() || step <= 0.0 || x1 < x0 || y1 < y0 {
        return Vec::new();
    }
    let nx = ((x1 - x0) / step).ceil() as usize + 1;
    let ny = ((y1 - y0) / step).ceil() as usize + 1;
    let x = |i: usize| (x0 + i as f64 * step).min(x1);
    let y = |j: usize| (y0 + j as f64 * step).min(y1);
    let values: Vec<f64> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .map(|(i, j)| f(x(i), y(j)))
        .collect();
    let v = |i: usize, j: usize| values[j * nx + i];
    let mut segments = Vec::new();
    for j in 0..ny.saturating_sub(1) {
        for i in 0..nx.saturating_sub(1) {
            // Corners counter-clockwise from (i, j); edge k joins corner k and corner k + 1.
            let corners = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)];
            let vals = corners.map(|(a, b)| v(a, b));
            let crossing = |k: usize| -> Option<[f64; 2]> {
                let (a, b) = (vals[k], vals[(k + 1) % 4]);
                if (a > 0.0) == (b > 0.0) {
                    return None;
                }
                let t = a / (a - b);
                let (p, q) = (corners[k], corners[(k + 1) % 4]);
                Some([
                    x(p.0) + t * (x(q.0) - x(p.0)),
                    y(p.1) + t * (y(q.1) - y(p.1)),
                ])
            };
            let edges: Vec<(usize, [f64; 2])> =
                (0..4).filter_map(|k| crossing(k).map(|p| (k, p))).collect();
            match edges.as_slice() {
                [(_, a), (_, b)] => segments.push([*a, *b]),
                [e0, e1, e2, e3] => {
                    let centre = f(0.5 * (x(i) + x(i + 1)), 0.5 * (y(j) + y(j + 1)));
                    if (centre > 0.0) == (vals[0] > 0.0) {
                        // Corners 0 and 2 connect through the centre: cut off corners 1 and 3.
                        segments.extend([[e0.1, e1.1], [e2.1, e3.1]]);
                    } else {
                        segments.extend([[e3.1, e0.1], [e1.1, e2.1]]);
                    }
                }
                _ => {}
            }
        }
    }
    segments
}

/// The learned curve of one query as segments in token-grid coordinates (column, row) of the
/// keys. `v = (c0, a, b, c, d, e)` defines `q(dx, dy) = c0 + a dx + b dy + c dx dy + d dx^2 +
/// e dy^2` with `(dx, dy)` the key's offset from the query `(row, col)` in patches. Conic form
/// (score `-|tau| q^2`): the zero set of `q`. Quadratic form (score `-|tau| q`): the minimum
/// ridge, where the gradient has no component along the Hessian's stiffest direction (a line;
/// none when `q` has no positive curvature).
pub fn learned_curve_segments(
    v: [f64; 6],
    form: ScoreForm,
    (row, col): (usize, usize),
    (rows, cols): (usize, usize),
) -> Vec<Segment> {
    let [_, a, b, c, d, e] = v;
    let (qx, qy) = (col as f64, row as f64);
    let q = move |x: f64, y: f64| {
        let (dx, dy) = (x - qx, y - qy);
        chi_nn::gpca::curve_basis(dx, dy)
            .iter()
            .zip(v)
            .map(|(basis, coefficient)| basis * coefficient)
            .sum::<f64>()
    };
    let xs = (0.0, cols.saturating_sub(1) as f64);
    let ys = (0.0, rows.saturating_sub(1) as f64);
    const STEP: f64 = 0.25;
    match form {
        ScoreForm::Conic => marching_zero_set(q, xs, ys, STEP),
        ScoreForm::Quadratic => {
            // Hessian [[2d, c], [c, 2e]]; its largest eigenvalue and eigenvector.
            let (hxx, hxy, hyy) = (2.0 * d, c, 2.0 * e);
            let mean = 0.5 * (hxx + hyy);
            let lambda = mean + (0.25 * (hxx - hyy).powi(2) + hxy * hxy).sqrt();
            if lambda.is_nan() || lambda <= 1e-9 {
                return Vec::new();
            }
            let u = if hxy.abs() > 1e-12 {
                let (ux, uy) = (lambda - hyy, hxy);
                let n = ux.hypot(uy);
                (ux / n, uy / n)
            } else if hxx >= hyy {
                (1.0, 0.0)
            } else {
                (0.0, 1.0)
            };
            let ridge = move |x: f64, y: f64| {
                let (dx, dy) = (x - qx, y - qy);
                u.0 * (a + hxx * dx + hxy * dy) + u.1 * (b + hxy * dx + hyy * dy)
            };
            marching_zero_set(ridge, xs, ys, STEP)
        }
    }
}

/// Token-grid coordinates (column, row) to Rerun image coordinates of the patch centres.
pub(crate) fn token_to_rerun_px(p: [f64; 2], patch: usize) -> [f32; 2] {
    let p_px = patch as f64;
    crate::to_rerun_px((p[0] + 0.5) * p_px - 0.5, (p[1] + 0.5) * p_px - 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_zero_set_lies_on_the_circle() {
        let segs = marching_zero_set(|x, y| x * x + y * y - 4.0, (-3.0, 3.0), (-3.0, 3.0), 0.1);
        assert!(segs.len() > 100);
        for p in segs.iter().flatten() {
            assert!((p[0].hypot(p[1]) - 2.0).abs() < 0.01, "{p:?}");
        }
    }

    #[test]
    fn initial_curves_follow_the_query_row() {
        // The model's starting point v = (1, 0, 0, 0, 0, 1): q = 1 + dy^2.
        let v = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let quad = learned_curve_segments(v, ScoreForm::Quadratic, (3, 2), (8, 10));
        assert!(!quad.is_empty());
        assert!(
            quad.iter().flatten().all(|p| (p[1] - 3.0).abs() < 1e-9),
            "{quad:?}"
        );
        // q > 0 everywhere: the conic has no zero set.
        assert!(learned_curve_segments(v, ScoreForm::Conic, (3, 2), (8, 10)).is_empty());
        // q = dy^2 - 1: rows 2 and 4.
        let conic = learned_curve_segments(
            [-1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ScoreForm::Conic,
            (3, 2),
            (8, 10),
        );
        assert!(
            conic
                .iter()
                .flatten()
                .all(|p| (p[1] - 2.0).abs() < 1e-9 || (p[1] - 4.0).abs() < 1e-9),
            "{conic:?}"
        );
        assert!(learned_curve_segments(
            [1.0, 0.5, 0.0, 0.0, 0.0, 0.0],
            ScoreForm::Quadratic,
            (3, 2),
            (8, 10)
        )
        .is_empty());
    }

    #[test]
    fn patch_centres_in_rerun_pixels() {
        assert_eq!(token_to_rerun_px([0.0, 0.0], 8), [4.0, 4.0]);
        assert_eq!(token_to_rerun_px([2.0, 1.0], 16), [40.0, 24.0]);
    }
}
