//! Where a training step's wall time goes: waiting for the batch, the forward pass, the loss
//! terms, the backward pass and the update (checks and Adam), and the median of each over a
//! run, which `chi train` prints at the end (what `docs/performance.md` compares with the
//! model's own step).

use std::fmt;
use std::time::Instant;

/// The seconds one step spent in each phase (or, from [`StepTimes::median`], the median of
/// each phase over several steps).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimes {
    /// Waiting for the batch (the prefetch thread prepares it while the previous step runs).
    pub data_wait: f64,
    /// Forward pass of the model (both views).
    pub forward: f64,
    /// The loss terms on the forward's output.
    pub loss: f64,
    /// The backward pass.
    pub backward: f64,
    /// Finiteness checks, gradient norm and the optimiser's update.
    pub update: f64,
}

impl StepTimes {
    /// The step's whole time.
    pub fn total(&self) -> f64 {
        self.data_wait + self.forward + self.loss + self.backward + self.update
    }

    /// The median of each phase over `steps` (zero for none); `total` of the result is the
    /// sum of the medians, not the median step.
    pub fn median(steps: &[StepTimes]) -> StepTimes {
        let median = |phase: fn(&StepTimes) -> f64| {
            let mut v: Vec<f64> = steps.iter().map(phase).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        };
        StepTimes {
            data_wait: median(|t| t.data_wait),
            forward: median(|t| t.forward),
            loss: median(|t| t.loss),
            backward: median(|t| t.backward),
            update: median(|t| t.update),
        }
    }

    /// Per phase the larger of the two (the slowest slice of a data-parallel step).
    pub fn max(self, other: StepTimes) -> StepTimes {
        StepTimes {
            data_wait: self.data_wait.max(other.data_wait),
            forward: self.forward.max(other.forward),
            loss: self.loss.max(other.loss),
            backward: self.backward.max(other.backward),
            update: self.update.max(other.update),
        }
    }
}

impl fmt::Display for StepTimes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "forward {:.3} s, loss {:.3} s, backward {:.3} s, update {:.3} s, waiting for data \
             {:.3} s",
            self.forward, self.loss, self.backward, self.update, self.data_wait
        )
    }
}

/// Seconds since `start`, and restarts it.
pub fn lap(start: &mut Instant) -> f64 {
    let now = Instant::now();
    let seconds = (now - *start).as_secs_f64();
    *start = now;
    seconds
}

#[cfg(test)]
mod tests {
    use super::*;

    fn times(v: [f64; 5]) -> StepTimes {
        StepTimes {
            data_wait: v[0],
            forward: v[1],
            loss: v[2],
            backward: v[3],
            update: v[4],
        }
    }

    #[test]
    fn the_median_is_taken_phase_by_phase() {
        let steps = [
            times([0.0, 3.0, 1.0, 9.0, 0.5]),
            times([2.0, 1.0, 1.5, 7.0, 0.1]),
            times([1.0, 2.0, 0.5, 8.0, 0.3]),
        ];
        let m = StepTimes::median(&steps);
        assert_eq!(m, times([1.0, 2.0, 1.0, 8.0, 0.3]));
        assert!((m.total() - 12.3).abs() < 1e-12);
        assert_eq!(StepTimes::median(&[]), StepTimes::default());
    }

    #[test]
    fn max_keeps_the_slower_of_each_phase() {
        let a = times([0.0, 3.0, 1.0, 9.0, 0.5]);
        let b = times([2.0, 1.0, 1.5, 7.0, 0.1]);
        assert_eq!(a.max(b), times([2.0, 3.0, 1.5, 9.0, 0.5]));
    }
}
