//! The `noise` input: standard normal draws from a ChaCha stream seeded by the request's seed alone, so the same
//! scene, model, seed and num_samples give the same bytes on any machine, in any batch, under any concurrency.
//! A contract v1.1 model's last `scene_noise_dim` components are one draw per sample, the same for every
//! pedestrian: they come from the seed's second stream, so that they depend neither on how many pedestrians the
//! scene has nor on their order.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `[S, N, K]` draws, row-major (sample, pedestrian, component), as the contract's `noise[0]`; the last `shared`
/// of each row are sample s's scene draws (0 for a v1 model, whose draws are then those it always had).
pub fn noise(seed: u64, samples: usize, peds: usize, k: usize, shared: usize) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shared = shared.min(k);
    if shared == 0 {
        return (0..samples * peds * k).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
    }
    let mut scene_rng = ChaCha8Rng::seed_from_u64(seed);
    scene_rng.set_stream(1);
    let mut out = Vec::with_capacity(samples * peds * k);
    for _ in 0..samples {
        let world: Vec<f32> = (0..shared).map(|_| scene_rng.sample::<f32, _>(StandardNormal)).collect();
        for _ in 0..peds {
            out.extend((0..k - shared).map(|_| rng.sample::<f32, _>(StandardNormal)));
            out.extend_from_slice(&world);
        }
    }
    out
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
        let a = noise(7, 3, 4, 24, 0);
        assert_eq!(a.len(), 3 * 4 * 24);
        assert_eq!(a, noise(7, 3, 4, 24, 0));
        assert_ne!(a, noise(8, 3, 4, 24, 0));
    }

    #[test]
    fn scene_draws_are_one_per_sample_whatever_the_pedestrians() {
        let (s, k, shared) = (3, 6, 4);
        let rows = |peds: usize| noise(11, s, peds, k, shared).chunks(k).map(<[f32]>::to_vec).collect::<Vec<_>>();
        let (two, five) = (rows(2), rows(5));
        for sample in 0..s {
            let world = &two[sample * 2][k - shared..];
            assert!(two[sample * 2..sample * 2 + 2].iter().all(|r| &r[k - shared..] == world));
            // the same world for a scene of five pedestrians: the scene stream does not depend on N
            assert!(five[sample * 5..sample * 5 + 5].iter().all(|r| &r[k - shared..] == world));
        }
        assert_ne!(two[0][k - shared..], two[2][k - shared..], "each sample its own world");
        assert_ne!(two[0][..k - shared], two[1][..k - shared], "each pedestrian its own draws");
        // all of K shared: every pedestrian's row is the world
        let all = noise(11, 1, 3, 4, 4);
        assert_eq!(all[0..4], all[4..8]);
        assert_eq!(all[0..4], all[8..12]);
    }

    #[test]
    fn draws_look_standard_normal() {
        let v = noise(1, 100, 10, 24, 0);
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
