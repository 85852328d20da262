//! The generator's own random numbers: SplitMix64 seeds a xoshiro256** state.
//!
//! Why in-house and not the `rand` crate: a synthetic session must be byte-identical for a given
//! `(seed, index)` forever, across crate upgrades. Both algorithms are tiny, public-domain and
//! fully specified (Vigna, <https://prng.di.unimi.it/>), so their streams can never change under
//! us. Floating-point helpers use only `+ - * /`, `sqrt`, `ln` and `cos`; `sqrt` is exact in IEEE
//! 754 and the platform `ln`/`cos` are the only place where two platforms could differ.
//!
//! Each concern of a session (scene, trajectory, gaze, camera timing, robot noise) draws from its
//! own stream, derived from the session seed and a stream name, so changing how the gaze is drawn
//! never moves a plate.

/// One step of SplitMix64: the finalizer is also a good 64-bit hash.
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    mix64(*state)
}

/// The SplitMix64 output function (a bijective 64-bit mixer).
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of session `index` of a run with `seed`: depends on nothing else, so adding sessions
/// to a run never changes the earlier ones.
pub fn session_seed(seed: u64, index: usize) -> u64 {
    mix64(mix64(seed ^ 0x6761_7A65_6C69_6E65) ^ (index as u64).wrapping_mul(0xD1B5_4A32_D192_ED03))
}

/// FNV-1a of a stream name, to derive independent streams from one session seed.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// A stateless hash of a few integers to a uniform value in [0, 1): pixel noise is drawn from
/// (frame, eye, pixel) so frames can be rendered in any order, in parallel, with the same bytes.
pub fn hash_unit(a: u64, b: u64, c: u64) -> f64 {
    let h = mix64(mix64(mix64(a) ^ b) ^ c);
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// xoshiro256**: 256 bits of state, period 2^256 - 1.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// Seed the four state words from SplitMix64, as the authors recommend.
    pub fn new(seed: u64) -> Rng {
        let mut sm = seed;
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Rng { s }
    }

    /// An independent stream for one concern of a session.
    pub fn stream(session_seed: u64, name: &str) -> Rng {
        Rng::new(mix64(session_seed ^ name_hash(name)))
    }

    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in [-half_width, half_width).
    pub fn jitter(&mut self, half_width: f64) -> f64 {
        self.uniform(-half_width, half_width)
    }

    /// Uniform integer in [0, n) (n > 0); the tiny modulo bias is irrelevant here.
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Standard normal (Box-Muller, one value per call for simplicity).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // (0, 1]: ln is finite
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_reference_values() {
        // First outputs of SplitMix64 seeded with 0 (Vigna's reference implementation).
        let mut s = 0u64;
        assert_eq!(splitmix64(&mut s), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(&mut s), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(7, "gaze").next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(
            Rng::stream(7, "gaze").next_u64(),
            Rng::stream(7, "scene").next_u64()
        );
        assert_ne!(session_seed(1, 0), session_seed(1, 1));
        assert_ne!(session_seed(1, 0), session_seed(2, 0));
        let mut r = Rng::new(3);
        for _ in 0..1000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
        }
    }
}
