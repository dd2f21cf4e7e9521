//! numpy's legacy random stream (`np.random.seed` / `RandomState`), so CrowdNav's test cases
//! can be regenerated exactly: CrowdNav seeds test case `i` with `np.random.seed(1000 + i)` and
//! draws with `np.random.random()`.
//!
//! - [`Mt19937::new`] is Matsumoto and Nishimura's `init_genrand` (what numpy's legacy seeding
//!   does with an integer seed below 2³²), [`Mt19937::next_u32`] is `genrand_int32`.
//! - [`Mt19937::random_sample`] is `genrand_res53`: a 53-bit double in [0, 1) from two draws.
//! - [`Mt19937::uniform`] and [`Mt19937::normal`] are numpy's legacy `uniform` and `normal`
//!   (Box-Muller in Marsaglia's polar form, the second value of each pair cached).
//!
//! Checked against numpy 2.x `RandomState` values in the tests (computed once and written in).

const N: usize = 624;
const M: usize = 397;
const MATRIX_A: u32 = 0x9908_b0df;
const UPPER_MASK: u32 = 0x8000_0000;
const LOWER_MASK: u32 = 0x7fff_ffff;

/// The 32-bit Mersenne Twister with numpy's legacy samplers.
#[derive(Clone)]
pub struct Mt19937 {
    mt: [u32; N],
    index: usize,
    cached_gauss: Option<f64>,
}

impl std::fmt::Debug for Mt19937 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mt19937")
            .field("index", &self.index)
            .finish_non_exhaustive()
    }
}

impl Mt19937 {
    /// `init_genrand(seed)`.
    pub fn new(seed: u32) -> Self {
        let mut mt = [0u32; N];
        mt[0] = seed;
        for i in 1..N {
            mt[i] = 1_812_433_253u32
                .wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30))
                .wrapping_add(i as u32);
        }
        Self {
            mt,
            index: N,
            cached_gauss: None,
        }
    }

    fn twist(&mut self) {
        for i in 0..N {
            let y = (self.mt[i] & UPPER_MASK) | (self.mt[(i + 1) % N] & LOWER_MASK);
            let mag = if y & 1 == 1 { MATRIX_A } else { 0 };
            self.mt[i] = self.mt[(i + M) % N] ^ (y >> 1) ^ mag;
        }
        self.index = 0;
    }

    /// `genrand_int32`.
    pub fn next_u32(&mut self) -> u32 {
        if self.index >= N {
            self.twist();
        }
        let mut y = self.mt[self.index];
        self.index += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^= y >> 18;
        y
    }

    /// `genrand_res53`: numpy's `random_sample()` / `random()`, in [0, 1).
    pub fn random_sample(&mut self) -> f64 {
        let a = (self.next_u32() >> 5) as f64;
        let b = (self.next_u32() >> 6) as f64;
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }

    /// numpy's legacy `uniform(low, high)`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.random_sample()
    }

    /// numpy's legacy `standard_normal()` (`legacy_gauss`).
    pub fn gauss(&mut self) -> f64 {
        if let Some(g) = self.cached_gauss.take() {
            return g;
        }
        loop {
            let x1 = 2.0 * self.random_sample() - 1.0;
            let x2 = 2.0 * self.random_sample() - 1.0;
            let r2 = x1 * x1 + x2 * x2;
            if r2 < 1.0 && r2 != 0.0 {
                let f = (-2.0 * r2.ln() / r2).sqrt();
                self.cached_gauss = Some(f * x1);
                return f * x2;
            }
        }
    }

    /// numpy's legacy `normal(loc, scale)`.
    pub fn normal(&mut self, loc: f64, scale: f64) -> f64 {
        loc + scale * self.gauss()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `np.random.RandomState(seed).random_sample(k)` from numpy 2.x.
    #[test]
    fn random_sample_matches_numpy() {
        let cases: [(u32, &[f64]); 4] = [
            (
                1000,
                &[
                    0.6535895854646095,
                    0.11500694312440574,
                    0.9502828643490245,
                    0.4821914014279982,
                    0.8724745351820353,
                ],
            ),
            (1001, &[0.30623217954880544, 0.26506356560750577, 0.19606006315115143]),
            (0, &[0.5488135039273248, 0.7151893663724195, 0.6027633760716439]),
            (u32::MAX, &[0.0976320289940138, 0.9123828453026218]),
        ];
        for (seed, want) in cases {
            let mut r = Mt19937::new(seed);
            for (k, w) in want.iter().enumerate() {
                assert_eq!(r.random_sample(), *w, "seed {seed} draw {k}");
            }
        }
    }

    /// `RandomState(1000).normal(0, 1, 5)` and `RandomState(1000).uniform(-2, 3, 3)`.
    #[test]
    fn normal_and_uniform_match_numpy() {
        let mut r = Mt19937::new(1000);
        let want = [
            -0.8044583035248052,
            0.3209315470898572,
            -0.025482880472072204,
            0.6443238284268146,
            -0.3007966727870205,
        ];
        for w in want {
            let g = r.normal(0.0, 1.0);
            assert!((g - w).abs() < 1e-15, "{g} vs {w}");
        }
        let mut r = Mt19937::new(1000);
        let want = [1.2679479273230476, -1.4249652843779712, 2.7514143217451226];
        for w in want {
            let u = r.uniform(-2.0, 3.0);
            assert!((u - w).abs() < 1e-15, "{u} vs {w}");
        }
    }

    /// The stream continues correctly across the 624-word state regeneration.
    #[test]
    fn reference_genrand_int32_after_many_draws() {
        // mt19937ar.c's published check: init_genrand(5489) gives 3499211612 first, and the
        // 10000th output of the default-seeded generator is 4123659995 (the C++11 standard's
        // mt19937 requirement).
        let mut r = Mt19937::new(5489);
        assert_eq!(r.next_u32(), 3_499_211_612);
        for _ in 1..9999 {
            r.next_u32();
        }
        assert_eq!(r.next_u32(), 4_123_659_995);
    }
}
