//! Metrics against values computed by hand.

use chi_train::metrics::{d1, depth_metrics, DepthMetrics, D1};

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-6, "{a} vs {b}");
}

#[test]
fn depth_metrics_match_hand_computed_values() {
    // Pixel 4 has no ground truth, pixel 5 is masked out.
    let pred = [1.5, 2.0, 4.0, 10.0, 7.0];
    let gt = [2.0, 2.0, 2.0, 0.0, 3.0];
    let valid = [true, true, true, true, false];
    let m = depth_metrics(&pred, &gt, &valid, 80.0, false);
    assert_eq!(m.pixels, 3);
    close(m.abs_rel, (0.25 + 0.0 + 1.0) / 3.0);
    close(m.sq_rel, (0.125 + 0.0 + 2.0) / 3.0);
    close(m.rmse, ((0.25 + 0.0 + 4.0) / 3.0f64).sqrt());
    close(
        m.rmse_log,
        (((2.0f64 / 1.5).ln().powi(2) + 0.5f64.ln().powi(2)) / 3.0).sqrt(),
    );
    // Ratios 4/3, 1, 2 against 1.25, 1.5625, 1.953125.
    close(m.a1, 1.0 / 3.0);
    close(m.a2, 2.0 / 3.0);
    close(m.a3, 2.0 / 3.0);
}

#[test]
fn the_cap_clamps_ground_truth_and_prediction() {
    // gt 90 and pred 100 both become 80; pred 1e-4 becomes 1e-3.
    let m = depth_metrics(&[100.0, 1e-4], &[90.0, 50.0], &[true, true], 80.0, false);
    close(m.abs_rel, (0.0 + (50.0 - 0.001) / 50.0) / 2.0);
    close(m.rmse, ((50.0f64 - 0.001).powi(2) / 2.0).sqrt());
}

#[test]
fn median_scaling_uses_the_medians_of_the_valid_pixels() {
    // Odd count: medians 2 (pred) and 4 (gt): pred becomes 2, 4, 6.
    let m = depth_metrics(&[1.0, 2.0, 3.0], &[2.0, 4.0, 7.0], &[true; 3], 80.0, true);
    close(m.abs_rel, (1.0 / 7.0) / 3.0);
    close(m.a1, 1.0);
    // Even count, gt 100 capped to 80: medians 2.5 and 5, pred becomes 2, 4, 6, 8.
    let m = depth_metrics(
        &[1.0, 2.0, 3.0, 4.0],
        &[2.0, 4.0, 6.0, 100.0],
        &[true; 4],
        80.0,
        true,
    );
    close(m.abs_rel, 72.0 / 80.0 / 4.0);
    close(m.a1, 0.75);
    assert_eq!(
        depth_metrics(&[1.0], &[0.0], &[true], 80.0, true),
        DepthMetrics::default()
    );
}

#[test]
fn d1_counts_errors_above_3px_and_5_percent() {
    // Errors 2 (ok), 4 > 0.7 (outlier), 4 <= 5.2 (ok), 0 (ok), no ground truth.
    let pred = [10.0, 10.0, 100.0, 50.0, 5.0];
    let gt = [12.0, 14.0, 104.0, 50.0, 0.0];
    let valid = [true; 5];
    let all = d1(&pred, &gt, &valid, None);
    assert_eq!(
        all,
        D1 {
            bg: None,
            fg: None,
            all: 0.25,
            pixels: 4
        }
    );
    let fg = [true, true, false, false, true];
    let split = d1(&pred, &gt, &valid, Some(&fg));
    assert_eq!(
        split,
        D1 {
            bg: Some(0.0),
            fg: Some(0.5),
            all: 0.25,
            pixels: 4
        }
    );
    assert_eq!(d1(&[f32::NAN], &[10.0], &[true], None).all, 1.0);
}

#[test]
fn set_means_are_per_image_means() {
    let a = DepthMetrics {
        abs_rel: 0.1,
        a1: 1.0,
        pixels: 10,
        ..Default::default()
    };
    let b = DepthMetrics {
        abs_rel: 0.3,
        a1: 0.5,
        pixels: 1000,
        ..Default::default()
    };
    let m = DepthMetrics::mean(&[a, b, DepthMetrics::default()]);
    close(m.abs_rel, 0.2); // pixel-weighted would be 0.298
    close(m.a1, 0.75);
    assert_eq!(m.pixels, 1010);
    let d = D1::mean(&[
        D1 {
            bg: Some(0.2),
            fg: None,
            all: 0.25,
            pixels: 4,
        },
        D1 {
            bg: Some(0.4),
            fg: Some(0.6),
            all: 0.5,
            pixels: 2,
        },
        D1::default(),
    ]);
    assert_eq!(d.pixels, 6);
    close(d.all, 0.375);
    close(d.bg.unwrap(), 0.3);
    close(d.fg.unwrap(), 0.6);
}
