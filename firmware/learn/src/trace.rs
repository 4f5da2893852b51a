//! Sparse eligibility traces of bounded length.
//!
//! A trace is a list of (state-action feature index, value) entries in a caller-provided slice.
//! The entries are kept sorted by index. Each step decays every entry, drops those below the
//! threshold, and merges φ_t in: the work is O(trace length + active features), never
//! O(number of features), and the weight updates that follow walk memory in order. When the
//! slice is full, the entry of smallest magnitude (the new one included) is evicted and counted.

use crate::features::FeatureView;
use crate::numerics::{Arith, Numerics};

/// Old entries per index of φ_t above which a merge takes them in runs, one loop per index
/// of φ_t ([`TraceView::merge_forward_long`]).
const RUN_LOOP_MIN_ENTRIES_PER_INDEX: usize = 2;

/// One trace entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TraceEntry<N: Numerics> {
    /// State-action feature index.
    pub index: u32,
    /// e_t at that index.
    pub value: N::Trace,
}

impl<N: Numerics> TraceEntry<N> {
    /// An unused slot.
    pub const EMPTY: Self = TraceEntry {
        index: 0,
        value: N::TRACE_ZERO,
    };
}

/// How φ_t enters the trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TraceKind {
    /// e ← decay·e + φ_t (thesis §5.2.7: "no limit was put on the size").
    Accumulating,
    /// e_i ← φ_t,i for the active i, e ← decay·e elsewhere (Singh & Sutton 1996).
    Replacing,
}

/// The active part of a trace: `slots[start..start + len]`.
///
/// The entries stay contiguous and sorted, but where they sit in the slots moves: each merge
/// writes the new trace `k` slots (φ_t's length) before the old one, so that no entry has to
/// move out of the way first; only when fewer than `k` slots are left before the trace does it
/// go back to the end of the slots. A trace of n entries in c slots thus moves once in
/// (c − n) / k steps instead of at every step.
pub(crate) struct TraceView<'a, N: Numerics> {
    pub slots: &'a mut [TraceEntry<N>],
    pub start: &'a mut usize,
    pub len: &'a mut usize,
}

impl<N: Numerics> TraceView<'_, N> {
    /// e_t = decay·e_{t−1} + φ_t: decays every entry (dropping those below `threshold`, or all
    /// of them when `zero`), then adds φ_t, entry `block + index[i]` getting `value(i)` added
    /// (accumulating) or set (replacing). The trace is kept sorted by index and `x.index` is
    /// strictly ascending, so this is a merge, O(len + k): one forward pass while the old
    /// trace and φ_t fit in the slots together, [`TraceView::decay_and_add_full`] otherwise.
    /// Returns the number of entries evicted because the trace was full.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn decay_and_add(
        &mut self,
        decay: N::Scale,
        zero: bool,
        threshold: N::Trace,
        block: u32,
        x: &FeatureView<'_, N>,
        weight: Option<N::Scale>,
        kind: TraceKind,
        arith: &mut Arith,
    ) -> u32 {
        let n = if zero { 0 } else { *self.len };
        let k = x.index.len();
        if n + k <= self.slots.len() {
            // Long traces take their old entries before each of φ_t's indices in one tight
            // loop; for short ones, runs of one or two entries, the loop costs more than it
            // saves. Both give the same entries.
            let runs = n > RUN_LOOP_MIN_ENTRIES_PER_INDEX * (k + 1);
            let one = |_: usize, _: &mut Arith| N::TRACE_ONE;
            let entry = |j: usize, arith: &mut Arith| entering(x, weight, j, arith);
            let (d, t, b) = (decay, threshold, block);
            match (weight, x.value, runs) {
                // Binary features entering unweighted, the common case: φ_i = 1.
                (None, None, true) => {
                    self.merge_forward_long(n, d, t, b, x.index, kind, arith, one)
                }
                (None, None, false) => self.merge_forward(n, d, t, b, x.index, kind, arith, one),
                (_, _, true) => self.merge_forward_long(n, d, t, b, x.index, kind, arith, entry),
                (_, _, false) => self.merge_forward(n, d, t, b, x.index, kind, arith, entry),
            }
            0
        } else {
            self.decay_and_add_full(decay, zero, threshold, block, x, weight, kind, arith)
        }
    }

    /// [`TraceView::decay_and_add`] when the old trace and φ_t fit in the slots together, in
    /// one forward pass: the n old entries are first moved to the end of the slots, then
    /// merged with φ_t from the front. The write position stays below the read position
    /// because n + k ≤ capacity. The entries and counters are those of
    /// [`TraceView::decay_and_add_full`] (a test checks it).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn merge_forward(
        &mut self,
        n: usize,
        decay: N::Scale,
        threshold: N::Trace,
        block: u32,
        index: &[u32],
        kind: TraceKind,
        arith: &mut Arith,
        value: impl Fn(usize, &mut Arith) -> N::Trace,
    ) {
        let k = index.len();
        let mut base = *self.start;
        if base < k {
            // Not enough room before the trace: it moves to the end of the slots.
            let end = self.slots.len() - n;
            self.slots.copy_within(base..base + n, end);
            base = end;
        }
        let capacity = base + n;
        let first = base - k;
        let (mut r, mut j, mut out) = (base, 0, first);
        // φ_t's next state-action index; u32::MAX once all are in (no index reaches it: a
        // learner has at most u32::MAX state-action features).
        let key_at = |j: usize| if j < k { block + index[j] } else { u32::MAX };
        let mut key = key_at(0);
        // Old entries (decayed, dropped below the threshold) and φ_t's, in index order.
        while r < capacity {
            let mut e = self.slots[r];
            if key < e.index {
                self.slots[out] = TraceEntry {
                    index: key,
                    value: value(j, arith),
                };
                out += 1;
                j += 1;
                key = key_at(j);
                continue;
            }
            r += 1;
            N::trace_scale(&mut e.value, decay, arith);
            let dropped = e.value == N::TRACE_ZERO || N::trace_below(e.value, threshold);
            if key == e.index {
                // Held by φ_t too; a dropped entry is entered afresh.
                let v = value(j, arith);
                j += 1;
                key = key_at(j);
                match kind {
                    TraceKind::Accumulating if !dropped => {
                        N::trace_add(&mut e.value, v, &mut arith.saturations)
                    }
                    _ => e.value = v,
                }
            } else if dropped {
                continue;
            }
            self.slots[out] = e;
            out += 1;
        }
        while j < k {
            self.slots[out] = TraceEntry {
                index: block + index[j],
                value: value(j, arith),
            };
            out += 1;
            j += 1;
        }
        *self.start = first;
        *self.len = out - first;
    }

    /// [`TraceView::merge_forward`] for a trace of several old entries per index of φ_t: the
    /// old entries below each index of φ_t in one tight loop ([`Numerics::trace_decay_run`]),
    /// then φ_t's entry. The entries and counters are those of
    /// [`TraceView::merge_forward`] (a test checks it).
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn merge_forward_long(
        &mut self,
        n: usize,
        decay: N::Scale,
        threshold: N::Trace,
        block: u32,
        index: &[u32],
        kind: TraceKind,
        arith: &mut Arith,
        value: impl Fn(usize, &mut Arith) -> N::Trace,
    ) {
        let k = index.len();
        let mut base = *self.start;
        if base < k {
            // Not enough room before the trace: it moves to the end of the slots.
            let end = self.slots.len() - n;
            self.slots.copy_within(base..base + n, end);
            base = end;
        }
        let first = base - k;
        // The reads (r) run ahead of the writes (out): r − out starts at k and falls by one
        // only for each index of φ_t the trace does not hold.
        let end = base + n;
        let slots = &mut self.slots[..end];
        let (mut r, mut out) = (base, first);
        let accumulate = kind == TraceKind::Accumulating;
        for (j, &i) in index.iter().enumerate() {
            let key = block + i;
            // The old entries before φ_t's next index.
            (r, out) = N::trace_decay_run(slots, r, end, out, key, decay, threshold, arith);
            let mut entry = TraceEntry {
                index: key,
                value: value(j, arith),
            };
            if let Some(&e) = slots.get(r) {
                if e.index == key {
                    // Held by the trace too; a dropped entry is entered afresh.
                    r += 1;
                    let mut decayed = e.value;
                    N::trace_scale(&mut decayed, decay, arith);
                    let dropped = decayed == N::TRACE_ZERO || N::trace_below(decayed, threshold);
                    if accumulate & !dropped {
                        N::trace_add(&mut decayed, entry.value, &mut arith.saturations);
                        entry.value = decayed;
                    }
                }
            }
            slots[out] = entry;
            out += 1;
        }
        // The old entries after φ_t's last index (below u32::MAX, which no index reaches).
        (_, out) = N::trace_decay_run(slots, r, end, out, u32::MAX, decay, threshold, arith);
        *self.start = first;
        *self.len = out - first;
    }

    /// [`TraceView::decay_and_add`] for any trace length: a forward pass that decays, drops
    /// and compacts and counts the new indices, then a backward merge in place, or, when the
    /// trace would overflow, the evicting path.
    #[allow(clippy::too_many_arguments)]
    #[cold]
    #[inline(never)]
    pub(crate) fn decay_and_add_full(
        &mut self,
        decay: N::Scale,
        zero: bool,
        threshold: N::Trace,
        block: u32,
        x: &FeatureView<'_, N>,
        weight: Option<N::Scale>,
        kind: TraceKind,
        arith: &mut Arith,
    ) -> u32 {
        let index = x.index;
        let value = |j: usize, arith: &mut Arith| entering(x, weight, j, arith);
        let k = index.len();
        // This path works on a trace at the start of the slots.
        let start = *self.start;
        if start > 0 {
            self.slots.copy_within(start..start + *self.len, 0);
            *self.start = 0;
        }
        // Pass 1: decay, drop and compact; count φ's indices that the trace does not hold.
        let n = if zero { 0 } else { *self.len };
        let (mut kept, mut j, mut fresh) = (0, 0, 0);
        for i in 0..n {
            let mut e = self.slots[i];
            N::trace_scale(&mut e.value, decay, arith);
            if e.value == N::TRACE_ZERO || N::trace_below(e.value, threshold) {
                continue;
            }
            while j < k && block + index[j] < e.index {
                fresh += 1;
                j += 1;
            }
            if j < k && block + index[j] == e.index {
                j += 1;
            }
            self.slots[kept] = e;
            kept += 1;
        }
        fresh += k - j;
        let len = kept;
        *self.len = len;
        if len + fresh > self.slots.len() {
            return self.add_evicting(block, index, value, kind, arith);
        }
        // Pass 2: merge from the back, in place, while fresh indices remain to be inserted
        // (w > i). Below the smallest of them every entry is already in place: the indices
        // left are all held by the trace, and only their values change.
        let mut w = len + fresh;
        let mut i = len;
        let mut j = k;
        while w > i {
            let key = block + index[j - 1];
            if i > 0 && self.slots[i - 1].index > key {
                self.slots[w - 1] = self.slots[i - 1];
                i -= 1;
            } else if i > 0 && self.slots[i - 1].index == key {
                let mut e = self.slots[i - 1];
                let v = value(j - 1, arith);
                match kind {
                    TraceKind::Accumulating => {
                        N::trace_add(&mut e.value, v, &mut arith.saturations)
                    }
                    TraceKind::Replacing => e.value = v,
                }
                self.slots[w - 1] = e;
                i -= 1;
                j -= 1;
            } else {
                self.slots[w - 1] = TraceEntry {
                    index: key,
                    value: value(j - 1, arith),
                };
                j -= 1;
            }
            w -= 1;
        }
        while j > 0 {
            let key = block + index[j - 1];
            while i > 0 && self.slots[i - 1].index > key {
                i -= 1;
            }
            // Pass 1 found every remaining index in the trace.
            let e = &mut self.slots[i - 1];
            let v = value(j - 1, arith);
            match kind {
                TraceKind::Accumulating => N::trace_add(&mut e.value, v, &mut arith.saturations),
                TraceKind::Replacing => e.value = v,
            }
            i -= 1;
            j -= 1;
        }
        *self.len = len + fresh;
        0
    }

    /// The active entries.
    #[inline(always)]
    pub fn entries(&self) -> &[TraceEntry<N>] {
        &self.slots[*self.start..*self.start + *self.len]
    }

    /// The slow path of [`TraceView::decay_and_add`] for a full trace: one feature at a time, the
    /// entry of smallest magnitude (the new one included) giving way.
    #[cold]
    fn add_evicting(
        &mut self,
        block: u32,
        index: &[u32],
        value: impl Fn(usize, &mut Arith) -> N::Trace,
        kind: TraceKind,
        arith: &mut Arith,
    ) -> u32 {
        let mut evicted = 0;
        for (j, &i) in index.iter().enumerate() {
            let key = block + i;
            let v = value(j, arith);
            let n = *self.len;
            let pos = self.slots[..n].partition_point(|e| e.index < key);
            if pos < n && self.slots[pos].index == key {
                match kind {
                    TraceKind::Accumulating => {
                        N::trace_add(&mut self.slots[pos].value, v, &mut arith.saturations)
                    }
                    TraceKind::Replacing => self.slots[pos].value = v,
                }
                continue;
            }
            if n < self.slots.len() {
                self.slots.copy_within(pos..n, pos + 1);
                self.slots[pos] = TraceEntry {
                    index: key,
                    value: v,
                };
                *self.len = n + 1;
                continue;
            }
            evicted += 1;
            if n == 0 {
                continue;
            }
            let mut smallest = 0;
            for e in 1..n {
                if N::trace_below(self.slots[e].value, self.slots[smallest].value) {
                    smallest = e;
                }
            }
            if !N::trace_below(self.slots[smallest].value, v) {
                continue; // the new entry is the smallest: it is the one dropped
            }
            // Remove the smallest, then insert the new entry in order.
            self.slots.copy_within(smallest + 1..n, smallest);
            let m = n - 1;
            let pos = self.slots[..m].partition_point(|e| e.index < key);
            self.slots.copy_within(pos..m, pos + 1);
            self.slots[pos] = TraceEntry {
                index: key,
                value: v,
            };
        }
        evicted
    }
}

/// The value the j-th feature of φ_t enters the trace with: φ_j, or c_t φ_j for TD(λ)-IS,
/// rounded like every other stored product.
#[inline(always)]
fn entering<N: Numerics>(
    x: &FeatureView<'_, N>,
    weight: Option<N::Scale>,
    j: usize,
    arith: &mut Arith,
) -> N::Trace {
    let mut v = x.value_at(j);
    if let Some(s) = weight {
        N::trace_scale(&mut v, s, arith);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::{Dither, Fixed, Numerics, Saturations};
    use std::vec::Vec;

    /// The one-pass merge gives the entries, length and counters of the two-pass path it
    /// replaces, for traces that share some, all or none of
    /// φ_t's indices, entries that decay below the threshold, both trace kinds, binary and
    /// valued features, TD(λ)-IS weights, traces anywhere in the slots (with and without
    /// room for φ_t before them), and traces short and long (both loops of the forward merge).
    #[test]
    fn forward_merge_equals_the_two_pass_path() {
        let mut rng = Dither::from_seed(3);
        let (mut below, mut moved, mut long) = (0, 0, 0);
        for round in 0..2000 {
            let capacity = 48;
            let n = (rng.next_u32() % 30) as usize;
            let mut keys: Vec<u32> = (0..n).map(|_| rng.next_u32() % 96).collect();
            keys.sort_unstable();
            keys.dedup();
            let mut slots = [TraceEntry::<Fixed>::EMPTY; 48];
            let start = (rng.next_u32() as usize) % (capacity - keys.len() + 1);
            for (slot, &index) in slots[start..].iter_mut().zip(&keys) {
                // Some entries land below the threshold after decay.
                let value = (rng.next_u32() >> 7) as i32 - (1 << 24);
                *slot = TraceEntry { index, value };
            }
            let len = keys.len();
            let block = [0u32, 32][round % 2];
            let k = 1 + (rng.next_u32() % 12) as usize;
            let mut index: Vec<u32> = (0..k).map(|_| rng.next_u32() % 64).collect();
            index.sort_unstable();
            index.dedup();
            let values: Vec<i32> = index.iter().map(|_| (rng.next_u32() >> 6) as i32).collect();
            let x = if round % 3 == 0 {
                FeatureView::<Fixed>::binary(&index)
            } else {
                FeatureView::valued(&index, &values).unwrap()
            };
            let mut sat = Saturations::default();
            let decay = Fixed::scale_from_wide(Fixed::wide_from_f64(
                [0.392, 0.196, 0.9, 1.7][round % 4],
                &mut sat,
            ));
            let weight = (round % 5 == 0)
                .then(|| Fixed::scale_from_wide(Fixed::wide_from_f64(2.5, &mut sat)));
            let kind = [TraceKind::Accumulating, TraceKind::Replacing][(round / 2) % 2];
            let zero = round % 11 == 0;
            let threshold = Fixed::trace_from_f64(1.0 / 64.0, &mut sat);

            let (mut a, mut len_a, mut arith_a) = (slots, len, Arith::new(1));
            let mut start_a = start;
            let mut view = TraceView {
                slots: &mut a[..capacity],
                start: &mut start_a,
                len: &mut len_a,
            };
            let evicted = view.decay_and_add(
                decay,
                zero,
                threshold,
                block,
                &x,
                weight,
                kind,
                &mut arith_a,
            );
            let (mut b, mut len_b, mut arith_b) = (slots, len, Arith::new(1));
            let mut start_b = start;
            let mut view = TraceView {
                slots: &mut b[..capacity],
                start: &mut start_b,
                len: &mut len_b,
            };
            let evicted_b = view.decay_and_add_full(
                decay,
                zero,
                threshold,
                block,
                &x,
                weight,
                kind,
                &mut arith_b,
            );
            assert!((if zero { 0 } else { len }) + index.len() <= capacity);
            assert_eq!((evicted, len_a), (evicted_b, len_b), "round {round}");
            let entries_b = &b[start_b..start_b + len_b];
            assert_eq!(a[start_a..start_a + len_a], *entries_b, "round {round}");
            moved += usize::from(start < index.len());
            long += usize::from(!zero && len > RUN_LOOP_MIN_ENTRIES_PER_INDEX * (index.len() + 1));
            assert_eq!(arith_a.saturations, arith_b.saturations, "round {round}");
            below += usize::from(len_b < len + index.len());
        }
        // The cases above include dropped and shared entries.
        assert!(below > 1000, "{below}");
        assert!(moved > 100 && moved < 1900, "{moved}");
        // Both loops of the forward merge.
        assert!(long > 300 && long < 1700, "{long}");
    }
}
