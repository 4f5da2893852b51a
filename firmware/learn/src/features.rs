//! Sparse feature vectors.
//!
//! A state is described by a few active features out of many (tile coding: one per tiling, plus
//! the last action and the bias unit). State-action features are one block of the state features
//! per action: φ(s, a) has the active indices of φ(s) shifted by `a · n_state_features`, so they
//! are never stored; the learner adds the offset.

use crate::numerics::Numerics;
use crate::StepError;

/// A borrowed sparse state-feature vector: the indices of the active features, strictly
/// ascending, and, unless the features are binary, their values.
#[derive(Clone, Copy, Debug)]
pub struct FeatureView<'a, N: Numerics> {
    /// Indices of the active state features, each < `n_state_features`.
    pub index: &'a [u32],
    /// Values of the active features (same length as `index`); `None` means all are 1.
    pub value: Option<&'a [N::Trace]>,
}

impl<'a, N: Numerics> FeatureView<'a, N> {
    /// Binary features: every listed index has value 1.
    pub fn binary(index: &'a [u32]) -> Self {
        FeatureView { index, value: None }
    }

    /// Features with values; `index` and `value` must have the same length.
    pub fn valued(index: &'a [u32], value: &'a [N::Trace]) -> Result<Self, StepError> {
        if index.len() != value.len() {
            return Err(StepError::FeatureValueLength {
                indices: index.len(),
                values: value.len(),
            });
        }
        Ok(FeatureView {
            index,
            value: Some(value),
        })
    }

    /// Number of active features.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// True if no feature is active.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The value of the i-th active feature.
    #[inline(always)]
    pub fn value_at(&self, i: usize) -> N::Trace {
        match self.value {
            Some(v) => v[i],
            None => N::TRACE_ONE,
        }
    }

    /// Checks every index against the number of state features, and that the indices are
    /// strictly ascending (the trace merges them in order; the tile coder writes them so).
    pub fn check(&self, n_state_features: usize) -> Result<(), StepError> {
        let mut previous: Option<u32> = None;
        for &i in self.index {
            if i as usize >= n_state_features {
                return Err(StepError::FeatureIndex {
                    index: i,
                    n_state_features,
                });
            }
            if previous.is_some_and(|p| p >= i) {
                return Err(StepError::UnsortedFeatures { index: i });
            }
            previous = Some(i);
        }
        Ok(())
    }

    /// [`FeatureView::check`] for views of any length, as [`crate::Learner::update`] takes
    /// them (hundreds of indices at nexting scale): a long view that [`ascending_below`] passes
    /// is valid; any other is walked in order by `check`, which names the first bad index.
    #[inline(always)]
    pub(crate) fn check_any_length(&self, n_state_features: usize) -> Result<(), StepError> {
        if self.index.len() > SHORT_VIEW && ascending_below(self.index, n_state_features) {
            return Ok(());
        }
        self.check(n_state_features)
    }
}

/// Views longer than this are checked by [`ascending_below`] first; a tile coder's few
/// indices (the thesis coder's 7) go straight to the walk in order.
const SHORT_VIEW: usize = 32;

/// Whether `index` is strictly ascending and below `n`, out of line: strictly ascending indices
/// are all below the last, so one comparison per pair, without a branch (the loop
/// vectorizes), and one bound.
#[inline(never)]
fn ascending_below(index: &[u32], n: usize) -> bool {
    let ascending = index
        .iter()
        .zip(index.iter().skip(1))
        .fold(true, |ok, (&a, &b)| ok & (a < b));
    ascending && index.last().is_some_and(|&last| (last as usize) < n)
}

/// An owned binary sparse feature vector with room for `K` active features (what the tile coder
/// writes into; no heap).
#[derive(Clone, Copy, Debug)]
pub struct StateFeatures<const K: usize> {
    len: usize,
    index: [u32; K],
}

impl<const K: usize> StateFeatures<K> {
    /// No active feature.
    pub const EMPTY: Self = StateFeatures {
        len: 0,
        index: [0; K],
    };

    /// Removes every feature.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds an active feature.
    pub fn push(&mut self, index: u32) -> Result<(), StepError> {
        if self.len >= K {
            return Err(StepError::TooManyFeatures { capacity: K });
        }
        self.index[self.len] = index;
        self.len += 1;
        Ok(())
    }

    /// The active indices.
    pub fn indices(&self) -> &[u32] {
        &self.index[..self.len]
    }

    /// A view for the learner.
    pub fn view<N: Numerics>(&self) -> FeatureView<'_, N> {
        FeatureView::binary(self.indices())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::{Dither, F64};
    use std::vec::Vec;

    /// `check_any_length` gives the error (or none) of `check`'s walk in order, for views short
    /// and long, valid, out of range, unsorted or repeated anywhere, empty or of one index.
    #[test]
    fn check_equals_the_walk_in_order() {
        let mut rng = Dither::from_seed(21);
        let (mut bad, mut good, mut long_good) = (0, 0, 0);
        for round in 0..4000 {
            let len = (rng.next_u32() % 80) as usize;
            let mut index: Vec<u32> = (0..len).map(|_| rng.next_u32() % 200).collect();
            if round % 2 == 0 {
                index.sort_unstable();
                index.dedup();
            }
            let n = [100, 150, 200, 1000][round % 4];
            let view = FeatureView::<F64>::binary(&index);
            let expected = view.check(n);
            assert_eq!(view.check_any_length(n), expected, "{index:?} < {n}");
            if expected.is_ok() {
                good += 1;
                long_good += usize::from(index.len() > SHORT_VIEW);
            } else {
                bad += 1;
            }
        }
        assert!(good > 500 && bad > 500, "{good} {bad}");
        assert!(long_good > 100, "{long_good}");
    }
}
