//! A training step split over threads (`Trainer::set_train_threads`) is the whole batch's step:
//! the same loss terms and, after a few steps, the same weights, up to float rounding.

mod synthetic;

use burn::prelude::*;
use foresight_policy::model::Context;
use foresight_policy::{Method, Trainer, WeightNormalization};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use synthetic::*;

/// The acting policy's action velocity at fixed inputs: what the weights compute.
fn action_velocity(trainer: &Trainer) -> Vec<f32> {
    let policy = trainer.policy();
    let dev = policy.device.clone();
    let n = 8;
    let ctx = Context {
        obs: Tensor::from_data(
            TensorData::new((0..n).map(|i| i as f32 / n as f32).collect(), [n, 1]),
            &dev,
        ),
        task: Tensor::from_data(TensorData::new(vec![0i64; n], [n]), &dev),
    };
    let x: Vec<f32> = (0..n * 2 * 2).map(|i| (i as f32 * 0.37).sin()).collect();
    let x = Tensor::<3>::from_data(TensorData::new(x, [n, 2, 2]), &dev);
    let sigma = Tensor::<1>::from_data(TensorData::new(vec![0.3f32; n], [n]), &dev);
    let v = policy.model.forward(x, sigma, &ctx);
    v.into_data().try_into_vec::<f32>().unwrap()
}

/// Five steps of `method` on the same batches with the step split over `threads` threads:
/// each step's (loss, action term, potential term, mean weight), and the weights' output.
fn train(
    method: Method,
    normalization: WeightNormalization,
    threads: usize,
) -> (Vec<[f32; 4]>, Vec<f32>) {
    let config = tiny_config(method).with_weight_normalization(normalization);
    let mut trainer = Trainer::new(config.clone(), identity(&config)).unwrap();
    trainer.set_train_threads(threads);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut stats = Vec::new();
    for _ in 0..5 {
        // 61 rows: the shards are uneven, and some hold fewer successes than others.
        let batch = mixed_quality_batch(&mut rng, 61, config.horizon, |c| c, None);
        let s = trainer.train_step(&batch).unwrap();
        stats.push([s.loss, s.action_loss, s.potential_loss, s.mean_weight]);
    }
    (stats, action_velocity(&trainer))
}

fn assert_same_step(method: Method, normalization: WeightNormalization, threads: usize) {
    let (serial, serial_out) = train(method, normalization, 1);
    let (split, split_out) = train(method, normalization, threads);
    for (step, (a, b)) in serial.iter().zip(&split).enumerate() {
        for (term, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                "{method:?} at {threads} threads, step {step}, term {term}: {x} against {y} \
                 on one thread"
            );
        }
    }
    let worst = max_abs_diff(&serial_out, &split_out);
    assert!(
        worst < 1e-3,
        "{method:?} at {threads} threads: the weights after five steps differ from the \
         one-thread step's by up to {worst}"
    );
    // The comparison can fail: training moved the weights well past that tolerance.
    let config = tiny_config(method);
    let untrained = action_velocity(&Trainer::new(config.clone(), identity(&config)).unwrap());
    let moved = max_abs_diff(&untrained, &serial_out);
    assert!(
        moved > 10.0 * worst.max(1e-4),
        "{method:?}: training moved the output by {moved}"
    );
}

#[test]
fn a_step_split_over_threads_is_the_whole_batchs_step_for_bc() {
    assert_same_step(Method::Bc, WeightNormalization::None, 2);
}

#[test]
fn a_step_split_over_threads_is_the_whole_batchs_step_for_filtered_bc() {
    assert_same_step(Method::FilteredBc, WeightNormalization::None, 3);
}

#[test]
fn a_step_split_over_threads_is_the_whole_batchs_step_for_decoupled() {
    assert_same_step(Method::Decoupled, WeightNormalization::None, 2);
    assert_same_step(Method::Decoupled, WeightNormalization::Success, 2);
}
