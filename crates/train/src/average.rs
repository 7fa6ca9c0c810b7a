//! Weight averaging of one run's checkpoints (stochastic weight averaging, Izmailov et al.
//! 2018): the mean of weights taken some iterations apart sits nearer the centre of the
//! region the optimiser wanders in at a fixed learning rate than any one of them, so it
//! smooths the swings between checkpoints that a small batch leaves.

use lf_sim::Weights;

/// The element-wise mean of `models` (one network): each element summed in f64 in the
/// order given, divided by their count, rounded to f32 once. `None` for no models or
/// models of different networks.
pub fn average_weights(models: &[Weights]) -> Option<Weights> {
    let first = models.first()?;
    if models.iter().any(|m| m.config != first.config) {
        return None;
    }
    let count = models.len() as f64;
    let tensors = first
        .tensors
        .iter()
        .map(|(name, t)| {
            let mut sum = vec![0.0f64; t.len()];
            for m in models {
                for (s, &x) in sum.iter_mut().zip(m.get(name)) {
                    *s += x as f64;
                }
            }
            (
                name.clone(),
                sum.iter().map(|s| (s / count) as f32).collect(),
            )
        })
        .collect();
    Some(Weights {
        config: first.config.clone(),
        tensors,
    })
}
