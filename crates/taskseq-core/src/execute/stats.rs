//! What the executor counts about itself: steps, overruns of the period, limited jerks, swaps,
//! and a histogram of step times (no allocation).

/// Buckets of the step-time histogram: 1 µs wide, the last one open-ended.
pub(crate) const TIME_BUCKETS: usize = 2048;

/// What the executor counted.
#[derive(Clone, PartialEq)]
pub struct Stats {
    /// Steps run.
    pub steps: u64,
    /// Steps that took longer than a control period.
    pub overruns: u64,
    /// The longest step (s).
    pub max_step_s: f64,
    /// (step, joint) pairs whose tracker's jerk the limits changed.
    pub limited: u64,
    /// New references swapped in (frame changes that reached the commands).
    pub swaps: u64,
    /// Step times in 1 µs buckets (the last holds everything above 2047 µs).
    histogram: [u32; TIME_BUCKETS],
}

impl Default for Stats {
    fn default() -> Self {
        Stats {
            steps: 0,
            overruns: 0,
            max_step_s: 0.0,
            limited: 0,
            swaps: 0,
            histogram: [0; TIME_BUCKETS],
        }
    }
}

impl std::fmt::Debug for Stats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stats")
            .field("steps", &self.steps)
            .field("overruns", &self.overruns)
            .field("max_step_s", &self.max_step_s)
            .field("step_p50_s", &self.step_time_quantile(0.5))
            .field("step_p99_s", &self.step_time_quantile(0.99))
            .field("limited", &self.limited)
            .field("swaps", &self.swaps)
            .finish()
    }
}

impl Stats {
    /// The step time (s) below which a share `p` in [0, 1] of the steps ran, to the
    /// microsecond (the upper edge of its bucket); 0 before any step.
    pub fn step_time_quantile(&self, p: f64) -> f64 {
        let total: u64 = self.histogram.iter().map(|&c| u64::from(c)).sum();
        if total == 0 {
            return 0.0;
        }
        let rank = (p.clamp(0.0, 1.0) * total as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (b, &c) in self.histogram.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return (b + 1) as f64 / 1e6;
            }
        }
        self.max_step_s
    }

    pub(crate) fn record(&mut self, took: f64, period: f64) {
        self.steps += 1;
        self.max_step_s = self.max_step_s.max(took);
        self.overruns += u64::from(took > period);
        let b = ((took * 1e6) as usize).min(TIME_BUCKETS - 1);
        self.histogram[b] = self.histogram[b].saturating_add(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_time_quantiles_come_from_the_histogram() {
        let mut s = Stats::default();
        assert_eq!(s.step_time_quantile(0.5), 0.0);
        for k in 0..100 {
            s.record(if k < 98 { 4.2e-6 } else { 0.5 }, 1e-3);
        }
        assert_eq!(s.step_time_quantile(0.5), 5e-6);
        assert_eq!(s.step_time_quantile(0.98), 5e-6);
        assert_eq!(s.step_time_quantile(0.99), TIME_BUCKETS as f64 / 1e6);
        assert_eq!((s.steps, s.overruns), (100, 2));
    }
}
