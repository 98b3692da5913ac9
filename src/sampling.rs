//! The `noise` input: standard normal draws from a ChaCha stream seeded by the request's seed alone, so the same
//! scene, model, seed and num_samples give the same bytes on any machine, in any batch, under any concurrency.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `[S, N, K]` draws, row-major (sample, pedestrian, component), as the contract's `noise[0]`.
pub fn noise(seed: u64, samples: usize, peds: usize, k: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..samples * peds * k).map(|_| rng.sample::<f32, _>(StandardNormal)).collect()
}

/// A fresh seed for a request that brought none. Kept below 2^53 so that JSON clients that read numbers as
/// doubles (JavaScript) can send it back unchanged to reproduce the answer.
pub fn fresh_seed() -> u64 {
    rand::rng().random_range(0..(1u64 << 53))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_bits_other_seed_other_bits() {
        let a = noise(7, 3, 4, 24);
        assert_eq!(a.len(), 3 * 4 * 24);
        assert_eq!(a, noise(7, 3, 4, 24));
        assert_ne!(a, noise(8, 3, 4, 24));
    }

    #[test]
    fn draws_look_standard_normal() {
        let v = noise(1, 100, 10, 24);
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean} var {var}");
    }

    #[test]
    fn fresh_seeds_fit_a_double() {
        for _ in 0..100 {
            assert!(fresh_seed() < 1 << 53);
        }
    }
}
