//! Batches prepared ahead of the optimiser: a producer thread reads, crops and jitters the
//! batches of the next steps while the current one trains, so data loading leaves the
//! training step's critical path. Batches are a pure function of the step (see
//! [`crate::data::StereoData::train_batch`]), so the order and the values are those of the
//! serial loop, and a resumed run sees the same batches.

use std::ops::Range;
use std::sync::mpsc::sync_channel;

/// Threads of the producer's own pool: reading a batch takes a few percent of a training
/// step, so one keeps ahead.
const LOADER_THREADS: usize = 1;

/// Runs `consume(step, produce(step))` for every step in order, with `produce` running up to
/// `depth + 1` steps ahead on a second thread (`depth` queued, one in its hands). The first error, of either side, ends the loop and
/// is returned (the producer stops at its next hand-over); no item is consumed out of order or
/// twice.
pub fn pipelined<T: Send, E: Send>(
    steps: Range<usize>,
    depth: usize,
    produce: impl Fn(usize) -> Result<T, E> + Sync,
    mut consume: impl FnMut(usize, T) -> Result<(), E>,
) -> Result<(), E> {
    std::thread::scope(|scope| {
        let (sender, receiver) = sync_channel::<Result<T, E>>(depth.max(1));
        let ahead = steps.clone();
        let produce = &produce;
        scope.spawn(move || {
            let run = move || {
                for step in ahead {
                    let item = produce(step);
                    let failed = item.is_err();
                    if sender.send(item).is_err() || failed {
                        return;
                    }
                }
            };
            // the producer's parallel iterators (a batch's frames read and cut in parallel)
            // run in a pool of their own: in the global pool, whose threads run the training
            // step's ops, they would queue behind those ops and hold them up in turn
            chi_nn::runtime::in_own_pool(LOADER_THREADS, "chi-loader", run);
        });
        let run = || {
            for step in steps {
                // the producer hands over every step until its first error; a closed channel
                // means it panicked, which the scope passes on
                let Ok(item) = receiver.recv() else {
                    break;
                };
                consume(step, item?)?;
            }
            Ok(())
        };
        let result = run();
        drop(receiver);
        result
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Duration;

    /// With every thread of the global pool busy until the producer's parallel work is done,
    /// the pipeline still runs: the producer has a pool of its own.
    #[test]
    fn the_producer_does_not_wait_for_the_global_pool() {
        use rayon::prelude::*;
        use std::sync::{mpsc, Arc, Mutex};
        let (release, released) = mpsc::channel::<()>();
        let released = Arc::new(Mutex::new(released));
        let (timed_out_tx, timed_out) = mpsc::channel::<bool>();
        let workers = rayon::current_num_threads();
        for _ in 0..workers {
            let (released, timed_out_tx) = (released.clone(), timed_out_tx.clone());
            rayon::spawn(move || {
                // a safety net only: released by the producer when it does not need this pool
                let wait = released
                    .lock()
                    .unwrap()
                    .recv_timeout(Duration::from_secs(60));
                timed_out_tx.send(wait.is_err()).unwrap();
            });
        }
        let mut sums = Vec::new();
        pipelined(
            0..3,
            1,
            |step| {
                let sum: usize = (0..64usize).into_par_iter().map(|k| k * step).sum();
                Ok::<_, String>(sum)
            },
            |_, sum| {
                sums.push(sum);
                Ok(())
            },
        )
        .unwrap();
        for _ in 0..workers {
            release.send(()).unwrap();
        }
        let timed_out: Vec<bool> = (0..workers).map(|_| timed_out.recv().unwrap()).collect();
        assert_eq!(sums, vec![0, 2016, 4032]);
        assert!(
            !timed_out.contains(&true),
            "the producer waited for the global pool"
        );
    }

    #[test]
    fn every_step_is_consumed_once_in_order_with_its_own_item() {
        let mut seen = Vec::new();
        pipelined(
            3..40,
            2,
            |step| Ok::<_, String>(step * step),
            |step, item| {
                seen.push((step, item));
                Ok(())
            },
        )
        .unwrap();
        let expected: Vec<(usize, usize)> = (3..40).map(|s| (s, s * s)).collect();
        assert_eq!(seen, expected);
    }

    #[test]
    fn a_producer_error_ends_the_loop_at_its_step() {
        let mut seen = Vec::new();
        let err = pipelined(
            0..100,
            3,
            |step| {
                if step == 7 {
                    Err(format!("batch {step} unreadable"))
                } else {
                    Ok(step)
                }
            },
            |step, _| {
                seen.push(step);
                Ok(())
            },
        )
        .unwrap_err();
        assert_eq!(err, "batch 7 unreadable");
        assert_eq!(seen, (0..7).collect::<Vec<_>>());
    }

    #[test]
    fn a_consumer_error_stops_the_producer_within_its_depth() {
        let produced = AtomicUsize::new(0);
        let err = pipelined(
            0..10_000,
            2,
            |step| {
                produced.fetch_add(1, Ordering::SeqCst);
                Ok::<_, String>(step)
            },
            |step, _| {
                if step == 5 {
                    Err("checkpoint failed".to_string())
                } else {
                    Ok(())
                }
            },
        )
        .unwrap_err();
        assert_eq!(err, "checkpoint failed");
        // steps 0..=5 consumed, at most `depth` queued and one in the producer's hands
        let n = produced.load(Ordering::SeqCst);
        assert!((6..=6 + 2 + 1).contains(&n), "{n} produced");
    }
}
