//! Through the whole model: on random-dot stereo pairs ([`chi_train::random_dot`]), where each
//! image alone holds no depth cue, training on the depth and the correspondence loss makes the
//! prediction beat the best constant, which only the cross-attention's path into the master
//! tokens allows, and makes the attention prefer the ground-truth match over the query's own
//! position. The monocular model (the cross-attention cut from the master path), trained the
//! same way, is the control that must fail.
//!
//! On the depth loss alone the micro model does not leave the constant in 1,000 steps
//! (docs/results.md, "Random-dot stereo"; `cargo run --release -p chi-train --example
//! random_dot`).

use chi_train::random_dot::{config, fit, score, DotTraining};

#[test]
fn depth_that_only_the_second_view_holds_is_learnt_through_the_cross_attention() {
    let training = DotTraining {
        steps: 800,
        lr: 1e-3,
        correspondence: 1.0,
        seed: 7,
    };
    let mono = score(&fit(&config(false), &training).unwrap()).unwrap();
    let stereo = score(&fit(&config(true), &training).unwrap()).unwrap();
    let (at_match, at_own, preferred) = stereo.attention.unwrap();
    eprintln!(
        "log error: constant {:.3}, mono {:.3}, stereo {:.3}; last block attention at match \
         {at_match:.4}, own {at_own:.4}, match preferred {preferred:.2}",
        stereo.constant, mono.log_error, stereo.log_error
    );
    assert!(
        mono.log_error > 0.8 * mono.constant,
        "the monocular control must fail: {mono:?}"
    );
    assert!(
        stereo.log_error < 0.5 * stereo.constant,
        "stereo must use the second view: {stereo:?}"
    );
    assert!(at_match > at_own && preferred > 0.5, "{stereo:?}");
}
