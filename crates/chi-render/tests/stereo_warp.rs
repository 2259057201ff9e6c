//! Stereo geometry end to end: warping the reference image into the master view with the ground
//! truth reproduces the master image where both views see the surface.

mod common;

use chi_dataset::ViewData;
use chi_geometry::{look_at, Camera, StereoRig};
use chi_render::Sampling;
use glam::{DVec2, DVec3, Vec3};

fn scene() -> chi_scene::Scene {
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-15.0, -15.0, -6.0),
        Vec3::new(30.0, 0.0, 0.0),
        Vec3::new(0.0, 30.0, 0.0),
    )
    .quad(
        Vec3::new(-15.0, -1.5, 5.0),
        Vec3::new(30.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -30.0),
    )
    .cuboid(Vec3::new(-0.8, -0.6, -3.5), Vec3::new(0.4, 0.5, -2.5));
    b.textured()
}

fn bilinear(v: &ViewData, p: DVec2) -> Option<[f64; 3]> {
    let (w, h) = (v.width as usize, v.height as usize);
    let (x0, y0) = (p.x.floor(), p.y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 as usize + 1 >= w || y0 as usize + 1 >= h {
        return None;
    }
    let (fx, fy) = (p.x - x0, p.y - y0);
    let (x0, y0) = (x0 as usize, y0 as usize);
    let at = |x: usize, y: usize, c: usize| v.rgb[3 * (y * w + x) + c] as f64;
    Some([0, 1, 2].map(|c| {
        let top = at(x0, y0, c) * (1.0 - fx) + at(x0 + 1, y0, c) * fx;
        let bottom = at(x0, y0 + 1, c) * (1.0 - fx) + at(x0 + 1, y0 + 1, c) * fx;
        top * (1.0 - fy) + bottom * fy
    }))
}

/// Mean absolute 8-bit error of master against the reference sampled at `warp(pixel)`, over
/// master pixels where the warp lands on a visible (unoccluded) reference pixel. The warp gives
/// the reference pixel and, for the occlusion check, the range the reference should see there.
fn warp_error(
    master: &ViewData,
    reference: &ViewData,
    warp: impl Fn(usize, usize, usize) -> Option<(DVec2, Option<f64>)>,
) -> (f64, usize) {
    let (mut sum, mut count) = (0.0, 0);
    for j in 0..master.height as usize {
        for i in 0..master.width as usize {
            let k = j * master.width as usize + i;
            if master.mask[k] == 0 {
                continue;
            }
            let Some((q, expected_range)) = warp(i, j, k) else {
                continue;
            };
            // Occlusion: the reference must see the same surface at q (compare ranges).
            let (qi, qj) = (q.x.round() as usize, q.y.round() as usize);
            let Some(&seen) = reference.range.get(qj * reference.width as usize + qi) else {
                continue;
            };
            if expected_range.is_some_and(|r| ((seen as f64) - r).abs() > 0.02 * r) {
                continue;
            }
            let Some(c) = bilinear(reference, q) else {
                continue;
            };
            sum += (0..3)
                .map(|ch| (c[ch] - master.rgb[3 * k + ch] as f64).abs())
                .sum::<f64>()
                / 3.0;
            count += 1;
        }
    }
    (sum / count.max(1) as f64, count)
}

/// Warp through the camera model: master range -> 3D point -> reference camera -> pixel.
/// With `scale` != 1 (a wrong depth) the occlusion check is off, so every pixel is compared.
fn range_warp<'a>(
    rig: &'a StereoRig,
    master: &'a ViewData,
    scale: f64,
) -> impl Fn(usize, usize, usize) -> Option<(DVec2, Option<f64>)> + 'a {
    move |i, j, k| {
        let d = rig.camera.unproject(DVec2::new(i as f64, j as f64))?;
        let p_ref = rig.to_reference(d * master.range[k] as f64 * scale);
        Some((
            rig.camera.project(p_ref)?,
            (scale == 1.0).then(|| p_ref.length()),
        ))
    }
}

fn render(camera: Camera) -> (StereoRig, Vec<(chi_geometry::View, ViewData)>) {
    let scene = scene();
    let rig = StereoRig::new(camera, 0.3);
    let pose = look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
    let sampling = Sampling { spp: 4, seed: 1 };
    let views = common::render_frame(&scene, &rig, &[pose], 0, sampling, false);
    (rig, views)
}

#[test]
fn pinhole_disparity_and_range_warps_reproduce_the_master_image() {
    let (rig, views) = render(Camera::pinhole_hfov(160, 120, 80.0).unwrap());
    let (master, reference) = (&views[0].1, &views[1].1);
    let disparity = master.disparity.as_ref().unwrap();
    let by_disparity = |scale: f64| {
        move |i: usize, j: usize, k: usize| {
            let q = DVec2::new(i as f64 - disparity[k] as f64 * scale, j as f64);
            let z = rig.camera.intrinsics.fx * rig.baseline / disparity[k] as f64;
            let d = rig.camera.unproject(q)?;
            Some((q, (scale == 1.0).then(|| z / d.z)))
        }
    };
    let (good, n) = warp_error(master, reference, by_disparity(1.0));
    assert!(n > 10_000, "{n} pixels compared");
    assert!(good < 2.0, "disparity warp error {good} / 255");
    let (wrong, _) = warp_error(master, reference, by_disparity(1.5));
    assert!(
        wrong > 4.0 * good,
        "a wrong disparity must warp worse: {wrong} vs {good}"
    );
    let (via_range, _) = warp_error(master, reference, range_warp(&rig, master, 1.0));
    assert!(via_range < 2.0, "range warp error {via_range}");
}

#[test]
fn fisheye_range_warp_reproduces_the_master_image() {
    let (rig, views) = render(Camera::equidistant_fov(320, 320, 190.0).unwrap());
    let (master, reference) = (&views[0].1, &views[1].1);
    let (good, n) = warp_error(master, reference, range_warp(&rig, master, 1.0));
    assert!(n > 40_000, "{n} pixels compared");
    // Residual is resampling error of the texture (it halves when the resolution doubles), not
    // geometry: the identity warp scores about 40 here.
    assert!(good < 4.0, "fisheye warp error {good} / 255");
    let (wrong, _) = warp_error(master, reference, range_warp(&rig, master, 0.6));
    assert!(
        wrong > 3.0 * good,
        "a wrong range must warp worse: {wrong} vs {good}"
    );
}
