//! The learner's own rounding bits: xoshiro128++ and the per-update rounding sequence.

/// The learner's own deterministic random bits for stochastic rounding: xoshiro128++
/// (Blackman & Vigna, "Scrambled linear pseudorandom number generators", 2021), seeded through
/// SplitMix64. Written out here (and checked against `rand_xoshiro` in the tests) because it
/// must be constructible in a `const` context, so that a bank can live in a `static`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dither {
    s: [u32; 4],
    /// Unused half of the last 32-bit draw ([`Dither::next_u16`]).
    spare: u32,
    /// The rounding sequence of the current update: one xoshiro draw at the start of every
    /// learner update, then a Weyl step per rounding ([`Dither::rounding_bits`]).
    pub(super) weyl: u32,
    has_spare: bool,
}

impl Dither {
    /// A generator whose state is all zero must never be used; this placeholder is replaced by
    /// [`Dither::from_seed`] when a learner is configured.
    pub const UNSEEDED: Dither = Dither {
        s: [0x9E37_79B9, 0x7F4A_7C15, 0xF39C_C060, 0x5CED_C834],
        spare: 0,
        weyl: 0,
        has_spare: false,
    };

    /// All zero: the placeholder inside an unconfigured learner's context (never used to
    /// round: configuring reseeds).
    pub const ZERO: Dither = Dither {
        s: [0; 4],
        spare: 0,
        weyl: 0,
        has_spare: false,
    };

    /// The state that `rand_xoshiro::Xoshiro128PlusPlus::seed_from_u64(seed)` produces.
    pub const fn from_seed(seed: u64) -> Dither {
        let mut state = seed;
        let mut s = [0u32; 4];
        let mut i = 0;
        while i < 2 {
            // SplitMix64 (Steele, Lea & Flood 2014), as rand_core's seed_from_u64 uses it.
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            s[2 * i] = z as u32;
            s[2 * i + 1] = (z >> 32) as u32;
            i += 1;
        }
        if s[0] == 0 && s[1] == 0 && s[2] == 0 && s[3] == 0 {
            return Dither::UNSEEDED;
        }
        Dither {
            s,
            spare: 0,
            weyl: 0,
            has_spare: false,
        }
    }

    /// The next 32 uniform bits.
    #[inline(always)]
    pub fn next_u32(&mut self) -> u32 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(7).wrapping_add(s[0]);
        let t = s[1] << 9;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(11);
        result
    }

    /// The next 16 uniform bits: each 32-bit draw serves two calls.
    #[inline(always)]
    pub fn next_u16(&mut self) -> u32 {
        if self.has_spare {
            self.has_spare = false;
            self.spare >> 16
        } else {
            self.spare = self.next_u32();
            self.has_spare = true;
            self.spare & 0xFFFF
        }
    }

    /// Starts the rounding sequence of one learner update: one 32-bit draw, r.
    #[inline(always)]
    pub(crate) fn start_update(&mut self) {
        self.weyl = self.next_u32();
    }

    /// 16 rounding bits: the top half of r + k·φ₃₂ for the k-th rounding of the update
    /// (φ₃₂ = 2³²/golden ratio, odd), one add instead of a generator step. r is uniform, so
    /// each r + k·φ₃₂ is uniform on 2³² values and every rounding is unbiased on its own
    /// (E[round(x)] = x, as with independent draws); within one update the roundings of
    /// different entries follow the golden-ratio sequence, which spreads their directions evenly
    /// instead of independently, and the next update draws a fresh r.
    #[inline(always)]
    pub(crate) fn rounding_bits(&mut self) -> u32 {
        weyl_step(&mut self.weyl)
    }

    /// Where the current update's rounding sequence stands, for [`Dither::rewind_rounding`].
    #[inline(always)]
    pub(crate) fn rounding_mark(&self) -> u32 {
        self.weyl
    }

    /// Puts the rounding sequence back to `mark`, so that the next roundings take the same
    /// bits as those after the mark did. A learner does this for each action block of one
    /// array update, so that the same feature's update is rounded the same way in every block:
    /// equal values stay equal, as they do in f64. Each rounding is still uniform on its own,
    /// so still unbiased.
    #[inline(always)]
    pub(crate) fn rewind_rounding(&mut self, mark: u32) {
        self.weyl = mark;
    }

    /// The raw state, for checkpoints.
    pub fn state(&self) -> [u32; 4] {
        self.s
    }

    /// The generator at a state [`Dither::state`] returned; `None` for the all-zero state,
    /// which xoshiro never leaves.
    pub const fn from_state(s: [u32; 4]) -> Option<Dither> {
        if s[0] == 0 && s[1] == 0 && s[2] == 0 && s[3] == 0 {
            return None;
        }
        Some(Dither {
            s,
            spare: 0,
            weyl: 0,
            has_spare: false,
        })
    }
}

/// One step of the rounding sequence ([`Dither::rounding_bits`]) on its state: adds
/// φ₃₂ = ⌊2³²/golden ratio⌋ (odd) and returns the top 16 bits. Loops that keep the state in a
/// local for their length step it with this too.
#[inline(always)]
pub(super) fn weyl_step(weyl: &mut u32) -> u32 {
    *weyl = weyl.wrapping_add(0x9E37_79B9);
    *weyl >> 16
}
