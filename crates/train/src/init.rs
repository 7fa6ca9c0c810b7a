//! Seeded initial parameters with the distributions DLF trains from.
//!
//! Sources: Open3D's `ContinuousConv` defaults (docs/design/cconv.md, "Layer options") are kernel
//! U(−0.05, 0.05) and bias zeros. DLF's `models/default_torch.py` builds each dense
//! layer as `torch.nn.Linear` and then overrides torch's default init explicitly with
//! `torch.nn.init.xavier_uniform_(weight)` and `torch.nn.init.zeros_(bias)`, so dense
//! biases are zero, not torch's U(±1/sqrt(fan_in)).

use lf_sim::{NetworkConfig, Weights};

use crate::SplitMix64;

/// Open3D's default kernel initialiser bound.
const KERNEL_BOUND: f32 = 0.05;

/// Initial weights for `config`, one SplitMix64 stream drawn through the tensors in
/// `parameter_shapes` order, so the same seed gives identical bits.
pub fn init_weights(config: &NetworkConfig, seed: u64) -> Weights {
    let mut rng = SplitMix64::new(seed);
    let tensors = config
        .parameter_shapes()
        .into_iter()
        .map(|(name, shape)| {
            let len: usize = shape.iter().product();
            let data: Vec<f32> = if name.ends_with(".kernel") {
                (0..len)
                    .map(|_| rng.uniform_f32(-KERNEL_BOUND, KERNEL_BOUND))
                    .collect()
            } else if name.ends_with(".weight") {
                // torch's xavier_uniform_ on [out, in]: a = sqrt(3)·sqrt(2/(fan_in+fan_out)).
                let (fan_out, fan_in) = (shape[0] as f64, shape[1] as f64);
                let a = (3.0f64.sqrt() * (2.0 / (fan_in + fan_out)).sqrt()) as f32;
                (0..len).map(|_| rng.uniform_f32(-a, a)).collect()
            } else {
                assert!(name.ends_with(".bias"), "unexpected parameter `{name}`");
                vec![0.0; len]
            };
            (name, data)
        })
        .collect();
    Weights {
        config: config.clone(),
        tensors,
    }
}
