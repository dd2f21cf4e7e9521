//! An exact priority queue for searches whose priorities only creep upwards: the open list of
//! `crate::nav::astar` (priority f = g + h) and the trial band of the fast marcher in
//! `crate::nav::distance` (priority T).
//!
//! Entry point: [`BucketQueue`], keyed by `u128` values built with [`key`]. A key is a
//! non-negative `f64` priority in the high 64 bits and a caller-chosen tie-break in the low 64
//! bits; keys compare as plain integers, so the order is "smaller priority, then smaller
//! tie-break" with no float comparisons. [`BucketQueue::pop`] returns exactly the smallest key
//! pushed and not yet popped, the same sequence a binary heap would give (a property test checks
//! this against `std::collections::BinaryHeap`), so swapping it in changes no result.
//!
//! Why not a heap: both searches push and pop hundreds of thousands of entries per query, and
//! a heap pays a chain of dependent, unpredictable comparisons on every pop. Here the priority
//! axis is cut into buckets `1 / buckets_per_unit` wide. Entries of later buckets are appended,
//! unsorted, to a ring of [`RING`] bucket vectors (`O(1)`); entries beyond the ring wait in a
//! small overflow heap. Only the lowest non-empty bucket is ever sorted, when it becomes the
//! active one, and popping from it is `O(1)`. Entries pushed into the active bucket or below it
//! (a priority that did not grow, e.g. a float rounding of f one ulp under its parent's) go to
//! a side heap that is merged on the fly, so arbitrary push orders stay exact; they are just not
//! the fast path. The searches' priorities grow by at most a few units per step, so almost every
//! entry takes the fast path when the ring spans more than that.
//!
//! Both searches delete lazily (a better entry is pushed, the old one is skipped when popped),
//! so a third to two fifths of their entries are stale. [`BucketQueue::pop_live`] drops those
//! when their bucket becomes active, before the sort, given a test of the caller's state:
//! fewer entries to sort and pop, and the test's look at each entry's cell warms the cache for
//! the pops that follow (measured in session 6: A* on Willow and the FMM both 10-20 % faster).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Bucket vectors in the ring: with `buckets_per_unit` b, the ring spans `RING / b` priority
/// units ahead of the active bucket.
pub const RING: usize = 1024;

/// The queue key of a non-negative priority and a tie-break (smaller pops first).
///
/// Non-negative `f64`s order like their bit patterns, which is what makes the integer
/// comparison right; a negative or NaN priority would sort wrongly, so it is a caller bug.
#[inline(always)]
pub fn key(priority: f64, tie: u64) -> u128 {
    debug_assert!(priority >= 0.0, "queue priority must be non-negative, got {priority}");
    ((priority.to_bits() as u128) << 64) | tie as u128
}

/// The priority of a key.
#[inline(always)]
pub fn priority(key: u128) -> f64 {
    f64::from_bits((key >> 64) as u64)
}

/// The tie-break of a key.
#[inline(always)]
pub fn tie(key: u128) -> u64 {
    key as u64
}

/// See the module doc.
#[derive(Debug)]
pub struct BucketQueue {
    buckets_per_unit: f64,
    /// The active bucket. Every entry of a bucket `<= cur` is in `sorted` or `late`.
    cur: u64,
    /// The active bucket's entries in descending order: the minimum is at the end.
    sorted: Vec<u128>,
    /// Entries pushed into the active bucket (or below it) after it was sorted.
    late: BinaryHeap<Reverse<u128>>,
    /// Bucket `b` in `(cur, cur + RING)` lives in `ring[b % RING]`, unsorted.
    ring: Vec<Vec<u128>>,
    ring_len: usize,
    /// Buckets `>= cur + RING`.
    overflow: BinaryHeap<Reverse<u128>>,
    len: usize,
}

impl BucketQueue {
    /// A queue whose buckets are `1 / buckets_per_unit` priority units wide.
    pub fn new(buckets_per_unit: f64) -> Self {
        assert!(
            buckets_per_unit.is_finite() && buckets_per_unit > 0.0,
            "buckets_per_unit must be positive, got {buckets_per_unit}"
        );
        Self {
            buckets_per_unit,
            cur: 0,
            sorted: Vec::new(),
            late: BinaryHeap::new(),
            ring: (0..RING).map(|_| Vec::new()).collect(),
            ring_len: 0,
            overflow: BinaryHeap::new(),
            len: 0,
        }
    }

    /// Empties the queue, keeping its memory.
    pub fn clear(&mut self) {
        if self.ring_len > 0 {
            for b in &mut self.ring {
                b.clear();
            }
        }
        self.ring_len = 0;
        self.sorted.clear();
        self.late.clear();
        self.overflow.clear();
        self.cur = 0;
        self.len = 0;
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    #[inline(always)]
    fn bucket(&self, k: u128) -> u64 {
        // Saturates: an infinite priority lands in the last bucket, i.e. in the overflow.
        (priority(k) * self.buckets_per_unit) as u64
    }

    #[inline]
    pub fn push(&mut self, k: u128) {
        self.len += 1;
        let b = self.bucket(k);
        if b <= self.cur {
            self.late.push(Reverse(k));
        } else if b - self.cur < RING as u64 {
            self.ring[(b % RING as u64) as usize].push(k);
            self.ring_len += 1;
        } else {
            self.overflow.push(Reverse(k));
        }
    }

    /// The smallest key, without removing it (it may have to activate the next bucket).
    #[inline]
    pub fn peek(&mut self) -> Option<u128> {
        loop {
            return match (self.sorted.last(), self.late.peek()) {
                (Some(a), Some(Reverse(b))) => Some((*a).min(*b)),
                (Some(a), None) => Some(*a),
                (None, Some(Reverse(b))) => Some(*b),
                (None, None) => {
                    if self.advance(&|_| true) {
                        continue;
                    }
                    None
                }
            };
        }
    }

    /// Removes and returns the smallest key.
    #[inline]
    pub fn pop(&mut self) -> Option<u128> {
        self.pop_live(|_| true)
    }

    /// [`Self::pop`] for searches with lazy deletion: entries that `live` rejects are dropped
    /// when their bucket becomes active, before it is sorted, so stale entries are neither
    /// sorted nor popped, and the look at each entry's search state brings it into the
    /// cache just before the bucket's pops need it. `live` must not revive an entry it once
    /// rejected; entries it rejects later are still popped (the caller skips them as before),
    /// so the live entries come out exactly as from [`Self::pop`].
    #[inline]
    pub fn pop_live(&mut self, live: impl Fn(u128) -> bool) -> Option<u128> {
        loop {
            let k = match (self.sorted.last(), self.late.peek()) {
                (Some(a), Some(Reverse(b))) if b < a => self.late.pop().map(|r| r.0),
                (Some(_), _) => self.sorted.pop(),
                (None, Some(_)) => self.late.pop().map(|r| r.0),
                (None, None) => {
                    if self.advance(&live) {
                        continue;
                    }
                    return None;
                }
            };
            self.len -= 1;
            return k;
        }
    }

    /// Makes the next non-empty bucket the active one; false when the queue is empty.
    #[inline(never)]
    fn advance(&mut self, live: &impl Fn(u128) -> bool) -> bool {
        let next = if self.ring_len > 0 {
            // Ring entries all lie in (cur, cur + RING), so this stops within the ring.
            let mut b = self.cur + 1;
            while self.ring[(b % RING as u64) as usize].is_empty() {
                b += 1;
            }
            b
        } else if let Some(Reverse(k)) = self.overflow.peek() {
            self.bucket(*k)
        } else {
            return false;
        };
        self.cur = next;
        let slot = &mut self.ring[(next % RING as u64) as usize];
        self.ring_len -= slot.len();
        // The active vector is empty here; swapping recycles both allocations.
        std::mem::swap(&mut self.sorted, slot);
        let before = self.sorted.len();
        self.sorted.retain(|k| live(*k));
        self.len -= before - self.sorted.len();
        self.sorted.sort_unstable_by(|a, b| b.cmp(a));
        // The window moved: overflow entries that now fall inside it join the ring (or the
        // active bucket), so every later bucket is found by the ring scan alone.
        while let Some(Reverse(k)) = self.overflow.peek().copied() {
            let b = self.bucket(k);
            if b > next && b - next >= RING as u64 {
                break;
            }
            self.overflow.pop();
            if b <= next {
                self.late.push(Reverse(k));
            } else {
                self.ring[(b % RING as u64) as usize].push(k);
                self.ring_len += 1;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn keys_order_by_priority_then_tie() {
        assert!(key(1.0, 5) < key(1.5, 0));
        assert!(key(1.0, 5) > key(1.0, 4));
        assert!(key(0.0, u64::MAX) < key(f64::MIN_POSITIVE, 0));
        assert!(key(1e300, 0) < key(f64::INFINITY, 0));
        let k = key(2.25, 77);
        assert_eq!((priority(k), tie(k)), (2.25, 77));
    }

    #[test]
    fn far_priorities_go_through_the_overflow() {
        let mut q = BucketQueue::new(4.0);
        for (i, p) in [1e6, 3.0, f64::INFINITY, 2000.0, 0.5, 3.0].iter().enumerate() {
            q.push(key(*p, i as u64));
        }
        assert_eq!(q.len(), 6);
        let got: Vec<(f64, u64)> = std::iter::from_fn(|| q.pop()).map(|k| (priority(k), tie(k))).collect();
        assert_eq!(
            got,
            vec![(0.5, 4), (3.0, 1), (3.0, 5), (2000.0, 3), (1e6, 0), (f64::INFINITY, 2)]
        );
        assert!(q.is_empty() && q.pop().is_none());
    }

    /// One step of a random workload: push a priority relative to the last popped one (which
    /// may be below it, in the active bucket, in the ring or far beyond it), or pop.
    #[derive(Debug, Clone)]
    enum Op {
        Push { delta: f64, tie: u64 },
        Pop,
    }

    fn ops() -> impl Strategy<Value = Vec<Op>> {
        let push = (
            prop_oneof![-2.0f64..0.0, 0.0f64..0.01, 0.0f64..8.0, Just(0.0), 300.0f64..5000.0,],
            0u64..6,
        )
            .prop_map(|(delta, tie)| Op::Push { delta, tie });
        proptest::collection::vec(prop_oneof![3 => push, 2 => Just(Op::Pop)], 1..400)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        /// `pop_live` returns the reference heap's sequence minus the rejected entries, and
        /// the rejected ones it does return (rejected only after their bucket was activated)
        /// are a subset of them; `len` stays consistent.
        #[test]
        fn pop_live_drops_only_rejected_entries(ops in ops(), dead in proptest::collection::vec(proptest::bool::ANY, 6)) {
            let mut q = BucketQueue::new(16.0);
            let mut reference = BinaryHeap::new();
            let mut last = 10.0f64;
            let alive = |k: u128| !dead[(tie(k) % 6) as usize];
            for op in &ops {
                match op {
                    Op::Push { delta, tie } => {
                        let k = key((last + delta).max(0.0), *tie);
                        q.push(k);
                        reference.push(Reverse(k));
                    }
                    Op::Pop => {
                        let got = q.pop_live(alive);
                        // Everything the reference pops before `got` must have been dropped.
                        loop {
                            let want = reference.pop().map(|r| r.0);
                            if want == got {
                                break;
                            }
                            let w = want.expect("pop_live returned a key the reference does not hold");
                            prop_assert!(!alive(w), "live key {w} skipped");
                        }
                        if let Some(k) = got {
                            last = priority(k);
                        }
                    }
                }
                prop_assert!(q.len() <= reference.len());
            }
            let rest: Vec<u128> = std::iter::from_fn(|| q.pop_live(alive)).collect();
            let want: Vec<u128> = std::iter::from_fn(|| reference.pop().map(|r| r.0)).collect();
            let want_live: Vec<u128> = want.iter().copied().filter(|k| alive(*k)).collect();
            let got_live: Vec<u128> = rest.iter().copied().filter(|k| alive(*k)).collect();
            prop_assert_eq!(got_live, want_live);
            prop_assert!(q.is_empty());
        }

        /// Pops come out exactly as from a binary heap of the same keys, for any interleaving,
        /// bucket width and reuse after `clear`.
        #[test]
        fn pops_match_a_binary_heap(ops in ops(), width in prop_oneof![Just(1.0), Just(16.0), Just(256.0)]) {
            let mut q = BucketQueue::new(width);
            for _round in 0..2 {
                let mut reference = BinaryHeap::new();
                let mut last = 10.0f64;
                for op in &ops {
                    match op {
                        Op::Push { delta, tie } => {
                            let k = key((last + delta).max(0.0), *tie);
                            q.push(k);
                            reference.push(Reverse(k));
                        }
                        Op::Pop => {
                            let want = reference.pop().map(|r| r.0);
                            prop_assert_eq!(q.peek(), want);
                            let got = q.pop();
                            prop_assert_eq!(got, want);
                            if let Some(k) = got {
                                last = priority(k);
                            }
                        }
                    }
                    prop_assert_eq!(q.len(), reference.len());
                }
                while let Some(Reverse(want)) = reference.pop() {
                    prop_assert_eq!(q.pop(), Some(want));
                }
                prop_assert_eq!(q.pop(), None);
                // Clearing a non-empty queue leaves nothing behind for the next round.
                q.push(key(1.0, 0));
                q.push(key(last + 3.0, 1));
                q.push(key(last + 9000.0, 2));
                q.clear();
                prop_assert!(q.is_empty() && q.peek().is_none());
            }
        }
    }
}
