//! Pairs whose two cameras take images of different sizes. The network reads both views on
//! one pixel grid, so the reference view is resampled onto the master's: its camera becomes
//! [`chi_geometry::Camera::resampled`] to the master's size (intrinsics scaled per axis, the lens kept, so the
//! pair's geometry stays exact) and its images are resampled to match. Colour is interpolated
//! bilinearly (pixel centres mapped as the camera maps them, edges replicated, no prefilter when
//! shrinking); range, depth, mask and foreground take the nearest source pixel, so they stay
//! values the renderer wrote; disparity is scaled with the horizontal focal length.

use chi_dataset::ViewData;
use chi_geometry::{StereoRig, View};

/// `rig` with its reference camera resampled to the master's image size, unchanged when the
/// sizes agree.
pub fn on_master_grid(rig: &StereoRig) -> StereoRig {
    let (master, reference) = (rig.camera, *rig.camera_of(View::Reference));
    if (master.width, master.height) == (reference.width, reference.height) {
        return *rig;
    }
    rig.with_reference_camera(reference.resampled(master.width, master.height))
}

/// `view` resampled to `width x height` (see the module docs); the labels are left out.
pub fn resample_view(view: ViewData, width: u32, height: u32) -> ViewData {
    if (view.width, view.height) == (width, height) {
        return view;
    }
    let (sw, sh) = (view.width as usize, view.height as usize);
    let (sx, sy) = (width as f64 / sw as f64, height as f64 / sh as f64);
    // the source coordinate of a target pixel centre, and the nearest source pixel
    let source = |u: usize, s: f64| (u as f64 + 0.5) / s - 0.5;
    let nearest =
        |u: usize, s: f64, n: usize| ((u as f64 + 0.5) / s).floor().min(n as f64 - 1.0) as usize;
    let pixels = (0..height as usize).flat_map(|j| (0..width as usize).map(move |i| (i, j)));
    // the nearest source pixel of each target pixel, for the maps that keep written values
    let from: Vec<usize> = pixels
        .clone()
        .map(|(i, j)| nearest(j, sy, sh) * sw + nearest(i, sx, sw))
        .collect();
    fn pick<T: Copy>(values: &[T], from: &[usize]) -> Vec<T> {
        from.iter().map(|&k| values[k]).collect()
    }
    let rgb = pixels
        .clone()
        .flat_map(|(i, j)| {
            let (x, y) = (
                source(i, sx).clamp(0.0, sw as f64 - 1.0),
                source(j, sy).clamp(0.0, sh as f64 - 1.0),
            );
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(sw - 1), (y0 + 1).min(sh - 1));
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            let at = |xi: usize, yi: usize, c: usize| view.rgb[3 * (yi * sw + xi) + c] as f64;
            (0..3).map(move |c| {
                let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
                let bottom = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
                (top * (1.0 - fy) + bottom * fy).round() as u8
            })
        })
        .collect();
    ViewData {
        width,
        height,
        rgb,
        range: pick(&view.range, &from),
        depth: view.depth.as_deref().map(|d| pick(d, &from)),
        disparity: view
            .disparity
            .as_deref()
            .map(|d| from.iter().map(|&k| d[k] * sx as f32).collect()),
        mask: pick(&view.mask, &from),
        foreground: view.foreground.as_deref().map(|f| pick(f, &from)),
        labels: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::Camera;

    fn view(width: u32, height: u32, rgb: Vec<u8>, range: Vec<f32>) -> ViewData {
        let n = (width * height) as usize;
        ViewData {
            width,
            height,
            rgb,
            range,
            depth: None,
            disparity: Some(vec![2.0; n]),
            mask: (0..n as u8).map(|k| 255 * (k % 2)).collect(),
            foreground: None,
            labels: None,
        }
    }

    /// Doubling a 2x1 view: colour at source centres -0.25, 0.25, 0.75, 1.25 (edges
    /// replicated), hand-computed; the nearest source pixel for range and mask; disparity
    /// doubled with the focal length.
    #[test]
    fn doubling_a_view_interpolates_colour_and_keeps_nearest_values() {
        let v = view(2, 1, vec![0, 100, 200, 100, 100, 100], vec![1.0, 5.0]);
        let up = resample_view(v, 4, 1);
        assert_eq!((up.width, up.height), (4, 1));
        let red: Vec<u8> = up.rgb.chunks(3).map(|p| p[0]).collect();
        assert_eq!(red, [0, 25, 75, 100]);
        assert_eq!(up.rgb[4], 100, "a constant channel stays constant");
        assert_eq!(up.range, [1.0, 1.0, 5.0, 5.0]);
        assert_eq!(up.mask, [0, 0, 255, 255]);
        assert_eq!(up.disparity.unwrap(), [4.0; 4]);
    }

    /// The rig of a pair of two sizes takes the reference camera resampled to the master's
    /// size; a pair of one size is left as it is.
    #[test]
    fn the_reference_camera_moves_onto_the_masters_grid() {
        let master = Camera::pinhole_hfov(64, 48, 90.0).unwrap();
        let small = Camera::pinhole_hfov(32, 24, 90.0).unwrap();
        let rig = StereoRig::new(master, 0.2);
        assert_eq!(on_master_grid(&rig), rig);
        let unlike = on_master_grid(&rig.with_reference_camera(small));
        let reference = unlike.camera_of(View::Reference);
        assert_eq!((reference.width, reference.height), (64, 48));
        assert_eq!(*reference, small.resampled(64, 48));
        assert!((reference.intrinsics.fx - master.intrinsics.fx).abs() < 1e-9);
    }
}
