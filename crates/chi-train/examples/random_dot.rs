//! The random-dot ablations of docs/results.md ("Random-dot stereo"): the micro model fitted
//! to [`chi_train::random_dot`] pairs with and without the correspondence loss and with
//! shared towers, each against its monocular control and the best constant.
//!
//! `cargo run [--release] -p chi-train --example random_dot -- [STEPS] [SEED]` (default 1000, 7).

use chi_model::config::Towers;
use chi_train::random_dot::{config, fit, score, DotTraining};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let steps = args.next().map_or(Ok(1000), |s| s.parse())?;
    let seed = args.next().map_or(Ok(7), |s| s.parse())?;
    println!("| model | correspondence weight | log error | best constant | attention at match / own | match preferred |");
    println!("|---|---|---|---|---|---|");
    for (name, stereo, shared) in [
        ("mono", false, false),
        ("stereo", true, false),
        ("stereo, shared towers", true, true),
    ] {
        for correspondence in [0.0, 0.1, 1.0] {
            if !stereo && correspondence > 0.0 {
                continue;
            }
            let mut cfg = config(stereo);
            if shared {
                cfg.towers = Towers::Shared;
            }
            let training = DotTraining {
                steps,
                lr: 1e-3,
                correspondence,
                seed,
            };
            let s = score(&fit(&cfg, &training)?)?;
            let (attention, preferred) = match s.attention {
                Some((m, o, p)) => (format!("{m:.3} / {o:.3}"), format!("{:.0} %", 100.0 * p)),
                None => ("-".into(), "-".into()),
            };
            println!(
                "| {name} | {correspondence} | {:.3} | {:.3} | {attention} | {preferred} |",
                s.log_error, s.constant
            );
        }
    }
    Ok(())
}
