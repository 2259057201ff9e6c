//! The random-dot ablations of docs/results.md ("Random-dot stereo"): the micro model fitted
//! to [`chi_train::random_dot`] pairs with and without the correspondence loss, with shared
//! towers and with the match-offset input of the blend MLP, against the monocular control and
//! the best constant.
//!
//! `cargo run [--release] -p chi-train --example random_dot -- [STEPS] [SEED]` (default 1000, 7);
//! `CHI_ROWS="mono,stereo + match offset"` runs only the named rows.

use chi_model::config::Towers;
use chi_train::random_dot::{config, fit, score, DotTraining};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let steps = args.next().map_or(Ok(1000), |s| s.parse())?;
    let seed = args.next().map_or(Ok(7), |s| s.parse())?;
    println!("| model | correspondence weight | log error | best constant | attention at match / own | match preferred |");
    println!("|---|---|---|---|---|---|");
    let only = std::env::var("CHI_ROWS").ok();
    for (name, stereo, shared, offset) in [
        ("mono", false, false, false),
        ("stereo", true, false, false),
        ("stereo + shared towers", true, true, false),
        ("stereo + match offset", true, false, true),
    ] {
        if only
            .as_ref()
            .is_some_and(|o| !o.split(',').any(|r| r == name))
        {
            continue;
        }
        for correspondence in [0.0, 0.1, 1.0] {
            if !stereo && correspondence > 0.0 {
                continue;
            }
            let mut cfg = config(stereo);
            if shared {
                cfg.towers = Towers::Shared;
            }
            cfg.match_offset = offset;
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
