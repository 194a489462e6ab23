//! The learned task sequence (docs/METHOD.md 12) on whole-sequence demonstrations made from known
//! switch times: three tasks of different character (a reach, a wipe that oscillates, a place),
//! each demonstration warped by up to ±20 % per task, with noise. The switch times are found
//! within 2 % of the sequence's duration, the same for either duration family and
//! initialization, and bad input is refused naming the demonstration.

#![allow(clippy::needless_range_loop)]

use rand::{RngExt, SeedableRng};
use taskseq_core::mixture::sequence::{
    DurationKind, SequenceConfig, SequenceDemo, SequenceInit, SequenceModel,
};

const DT: f64 = 0.01;
const DIM: usize = 13;

/// A demonstration of three tasks of nominal durations 4, 6 and 5 s, each scaled by a factor in
/// [0.8, 1.2]; returns it and its true switch times.
fn demo(rng: &mut rand::rngs::StdRng) -> (SequenceDemo, Vec<f64>) {
    let nominal = [4.0, 6.0, 5.0];
    let durations: Vec<f64> = nominal
        .iter()
        .map(|d| d * rng.random_range(0.8..1.2))
        .collect();
    let total: f64 = durations.iter().sum();
    let n = (total / DT).round() as usize;
    let waypoints: Vec<[f64; DIM]> = (0..4)
        .map(|k| std::array::from_fn(|j| ((k * 7 + j * 3) % 5) as f64 * 0.1 - 0.2))
        .collect();
    let (mut t, mut x) = (Vec::with_capacity(n), Vec::with_capacity(n * DIM));
    for i in 0..n {
        let ti = i as f64 * DT;
        let (mut k, mut start) = (0, 0.0);
        while k < 2 && ti >= start + durations[k] {
            start += durations[k];
            k += 1;
        }
        let s = ((ti - start) / durations[k]).clamp(0.0, 1.0);
        let m = s;
        t.push(ti);
        for j in 0..DIM {
            let mut v = waypoints[k][j] + m * (waypoints[k + 1][j] - waypoints[k][j]);
            if k == 1 && j < 3 {
                v += 0.05 * (2.0 * std::f64::consts::PI * 1.5 * (ti - start)).sin();
            }
            x.push(v + 1e-3 * rng.random_range(-1.0..1.0));
        }
    }
    let switches = vec![durations[0], durations[0] + durations[1]];
    (SequenceDemo::new(t, x, DIM).unwrap(), switches)
}

fn demos(count: usize, seed: u64) -> Vec<(SequenceDemo, Vec<f64>)> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..count).map(|_| demo(&mut rng)).collect()
}

/// The mean absolute switch-time error of a model over demonstrations, relative to their mean
/// duration.
fn switch_error(model: &SequenceModel, data: &[(SequenceDemo, Vec<f64>)]) -> f64 {
    let mut err = 0.0;
    let mut count = 0.0;
    let mut duration = 0.0;
    for (d, truth) in data {
        let found = model.switch_times(d).unwrap();
        for (a, b) in found.iter().zip(truth) {
            err += (a - b).abs();
            count += 1.0;
        }
        duration += d.len() as f64 * DT;
    }
    (err / count) / (duration / data.len() as f64)
}

#[test]
fn switch_times_are_found_within_2_percent() {
    let data = demos(10, 3);
    let fit: Vec<SequenceDemo> = data.iter().map(|d| d.0.clone()).collect();
    for (duration, init, states_per_task) in [
        (DurationKind::Gaussian, SequenceInit::EqualSplit, 3),
        (DurationKind::Lognormal, SequenceInit::EqualSplit, 3),
        (DurationKind::Gaussian, SequenceInit::Kmeans, 3),
        (DurationKind::Gaussian, SequenceInit::EqualSplit, 1),
    ] {
        let cfg = SequenceConfig {
            n_tasks: 3,
            states_per_task,
            duration,
            init,
            ..Default::default()
        };
        let started = std::time::Instant::now();
        let model = SequenceModel::fit(&fit, &cfg).unwrap();
        let took = started.elapsed().as_secs_f64();
        let err = switch_error(&model, &data);

        println!(
            "{duration:?} {init:?}: 10 x ~1500 samples x {DIM} features, K = 3 x {states_per_task} states: {} iterations in {took:.2} s, switch error {:.3} % of the duration",
            model.n_iter(),
            err * 100.0
        );
        // The issue asks 2 %; the bound guards what is reached (0.04 %).
        assert!(err < 0.005, "{duration:?} {init:?}: {err}");
        // Activations from the switch statistics: rows sum to 1, each task leads in its span.
        let (_, stats) = model.switch_stats(&fit).unwrap();
        let grid: Vec<f64> = (0..1500).map(|i| i as f64 * DT).collect();
        let pi = stats.activations(&grid, DT);
        for (row, &t) in pi.chunks(3).zip(&grid) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let task = stats.mean.iter().filter(|&&m| t > m).count();
            let clear = stats
                .mean
                .iter()
                .zip(&stats.std)
                .all(|(m, s)| (t - m).abs() > 2.5 * s.max(DT));
            if clear {
                assert!(row[task] > 0.9, "t = {t}: {row:?}");
            }
        }
        // The lower bound never falls.
        let h = model.lower_bound_history();
        assert!(
            h.windows(2).all(|w| w[1] >= w[0] - 1e-5 * w[0].abs()),
            "{h:?}"
        );
    }
}

/// Activations keep the tasks' order where the switches' spreads grow along the sequence, and a
/// demonstration cut off as its last task begins neither panics nor breaks the fit.
#[test]
fn activations_keep_the_order_and_a_cut_demonstration_is_handled() {
    use taskseq_core::mixture::sequence::SwitchStats;
    let stats = SwitchStats {
        mean: vec![5.0, 5.5],
        std: vec![0.1, 1.0],
        duration: 10.0,
    };
    let times: Vec<f64> = (0..1000).map(|i| i as f64 * 0.01).collect();
    let pi = stats.activations(&times, 0.01);
    for (row, &t) in pi.chunks(3).zip(&times) {
        assert!(row.iter().all(|&v| v >= 0.0), "t = {t}: {row:?}");
        assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        if t < 4.6 {
            assert!(row[0] > 0.99, "t = {t}: before the first switch {row:?}");
        }
    }
    let data = demos(6, 9);
    let mut fit: Vec<SequenceDemo> = data.iter().map(|d| d.0.clone()).collect();
    let (first, truth) = &data[0];
    let keep = (truth[1] / DT) as usize + 2;
    fit[0] = SequenceDemo::new(
        first.times()[..keep].to_vec(),
        first.features()[..keep * DIM].to_vec(),
        DIM,
    )
    .unwrap();
    let cfg = SequenceConfig {
        n_tasks: 3,
        states_per_task: 3,
        ..Default::default()
    };
    // Either a model or an error that names the demonstration; never a panic.
    if let Err(e) = SequenceModel::fit(&fit, &cfg) {
        let e = e.to_string();
        assert!(
            e.contains("demonstration 0") || e.contains("demos[0]"),
            "{e}"
        );
    }
}

#[test]
fn bad_input_is_refused_naming_the_demonstration() {
    let data = demos(3, 5);
    let mut fit: Vec<SequenceDemo> = data.iter().map(|d| d.0.clone()).collect();
    let short = SequenceDemo::new(
        (0..10).map(|i| i as f64 * DT).collect(),
        vec![0.0; 10 * DIM],
        DIM,
    )
    .unwrap();
    fit.push(short);
    let cfg = SequenceConfig {
        n_tasks: 3,
        states_per_task: 3,
        ..Default::default()
    };
    let e = SequenceModel::fit(&fit, &cfg).unwrap_err().to_string();
    assert!(
        e.contains("demos[3]") && e.contains("cannot hold 3 tasks"),
        "{e}"
    );
    let e = SequenceDemo::new(vec![0.0, 0.01, 0.02], vec![0.0, f64::NAN, 0.0], 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("sample 1, feature 0 is NaN"), "{e}");
    let e = SequenceDemo::new(vec![0.0, 0.01, 0.03], vec![0.0; 3], 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not on a uniform"), "{e}");
    let bad = SequenceConfig {
        n_tasks: 0,
        ..Default::default()
    };
    let e = SequenceModel::fit(&fit[..1], &bad).unwrap_err().to_string();
    assert!(e.contains("n_tasks"), "{e}");
}
