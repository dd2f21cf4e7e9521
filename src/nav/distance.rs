//! Distance fields: how far each cell is from the nearest obstacle, for the planner's d(n) term
//! (the paper's equation 1) and for inflation.
//!
//! Three methods, chosen by [`DistanceMethod`]:
//! - [`edt_cells`]: the exact Euclidean distance transform (Felzenszwalb & Huttenlocher's lower
//!   envelope of parabolas, two separable passes, O(n)). Exact and the fastest, so it is the
//!   planner's default.
//! - [`fmm_from_sources`] with [`FmmOrder::First`] or [`FmmOrder::Second`]: the fast marching
//!   method (Sethian) solving |∇T| = 1 from the obstacle cells, first or second-order upwind
//!   like scikit-fmm. The original code used pyfmm's first-order march from the obstacle cells.
//! - [`signed_distance_fmm`]: scikit-fmm's `distance(phi, dx=1)` on a level-set function, with
//!   the same sub-cell initialisation of the cells next to the zero contour. Used to compare
//!   accuracy and speed with scikit-fmm on the same input.
//!
//! [`DistanceField`] wraps a result in meters with the map's geometry. For an occupancy grid the
//! distance of a cell is measured between cell centres: 0 on an obstacle cell, one resolution
//! on its 4-neighbours. Cells with no obstacle anywhere on the map get `f64::INFINITY`.
//!
//! Implementation notes. The EDT's vertical pass runs as row sweeps (sequential memory) and
//! is exact in integers; its row pass is exact in f64. The marcher works on a grid padded by
//! two border cells (no bounds tests in the stencil), keeps one byte of flags per cell and the
//! trial band in a [`BucketQueue`] (`crate::nav::queue`) with lazy deletion instead of
//! scikit-fmm's indexed heap with decrease-key: the march pops cells in the same order (value,
//! then cell index for determinism), so the results are bit-identical, but pushes and pops are
//! `O(1)` and no heap position map is written on every update (the heap was half of the
//! march's time); stale entries are dropped unsorted when their bucket becomes active
//! ([`BucketQueue::pop_live`]). A second-order update that
//! would exceed the smallest known neighbour plus one cell is clamped to that value, which
//! keeps the field 1-Lipschitz on grid neighbours (scikit-fmm has no such clamp; it changes
//! nothing where the upwind stencil is well-posed).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::geom::Point2;
use super::grid::{Cell, CellState, MapLimits, OccupancyGrid};
use super::queue::{self, BucketQueue};

#[derive(Debug, Error, PartialEq)]
pub enum DistanceError {
    #[error("level-set function has {len} values, expected width {width} x height {height} = {}", .width * .height)]
    SizeMismatch { len: usize, width: usize, height: usize },
    #[error("level-set function is not finite at index {index} (value {value})")]
    NotFinite { index: usize, value: f64 },
    #[error("level-set function has no zero contour (all values have the same sign)")]
    NoContour,
}

/// Which algorithm computes the obstacle distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DistanceMethod {
    /// Exact Euclidean distance transform (the default: exact and fastest).
    #[default]
    Edt,
    /// First-order fast marching.
    Fmm1,
    /// Second-order fast marching.
    Fmm2,
}

/// Upwind order of the fast marching stencil.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FmmOrder {
    First,
    Second,
}

/// "No source in this column" in the vertical pass of the EDT.
const NO_SOURCE: u32 = u32::MAX;

/// Exact Euclidean distance, in cells, from every cell centre to the nearest `source` cell
/// centre (row-major, `width` x `height`). Infinity everywhere when there is no source.
pub fn edt_cells(sources: &[bool], width: usize, height: usize) -> Vec<f64> {
    assert_eq!(sources.len(), width * height, "sources must be width x height");
    let mut out = vec![0.0; width * height];
    edt_into(sources, width, height, 1.0, &mut out);
    out
}

/// `out[i] = scale · EDT(i)` (see [`edt_cells`]).
///
/// Pass 1, the vertical 1-D distance to the nearest source of the same column, runs as two
/// sweeps over whole rows (down, then up), so every access is sequential and vectorisable
/// instead of striding down columns. It is exact in integers. Pass 2 is the lower envelope of
/// parabolas along each row with scratch allocated once; all its values are integers below
/// 2^53, so f64 keeps it exact (f32 would not be for rows longer than ~2900 cells).
fn edt_into(sources: &[bool], width: usize, height: usize, scale: f64, out: &mut [f64]) {
    let n = width * height;
    debug_assert!(sources.len() == n && out.len() == n);
    if n == 0 {
        return;
    }
    let mut vertical = vec![NO_SOURCE; n];
    for (v, s) in vertical[..width].iter_mut().zip(&sources[..width]) {
        if *s {
            *v = 0;
        }
    }
    for y in 1..height {
        let (done, rest) = vertical.split_at_mut(y * width);
        let above = &done[(y - 1) * width..];
        let src = &sources[y * width..(y + 1) * width];
        for ((v, a), s) in rest[..width].iter_mut().zip(above).zip(src) {
            // NO_SOURCE saturates, so "no source above" stays that.
            *v = if *s { 0 } else { a.saturating_add(1) };
        }
    }
    for y in (0..height - 1).rev() {
        let (head, below) = vertical.split_at_mut((y + 1) * width);
        for (v, b) in head[y * width..].iter_mut().zip(&below[..width]) {
            *v = (*v).min(b.saturating_add(1));
        }
    }
    let mut env = Envelope::new(width);
    for (col_d, out_row) in vertical.chunks_exact(width).zip(out.chunks_exact_mut(width)) {
        env.squared_row(col_d, out_row);
        for o in out_row.iter_mut() {
            *o = o.sqrt() * scale;
        }
    }
}

/// Scratch of one row of the Felzenszwalb–Huttenlocher transform, sized once.
struct Envelope {
    /// Vertices (columns) of the parabolas on the lower envelope.
    v: Vec<u32>,
    /// f(v[k]): the squared vertical distance at that column.
    f: Vec<f64>,
    /// f(v[k]) + v[k]², the part of the intersection formula that depends on the vertex only.
    fv: Vec<f64>,
    /// Parabola k is lowest on [z[k], z[k + 1]].
    z: Vec<f64>,
}

impl Envelope {
    fn new(width: usize) -> Self {
        Self {
            v: vec![0; width],
            f: vec![0.0; width],
            fv: vec![0.0; width],
            z: vec![0.0; width + 1],
        }
    }

    /// `out[q] = min_p (q − p)² + vertical[p]²`, infinity when the row has no finite entry.
    fn squared_row(&mut self, vertical: &[u32], out: &mut [f64]) {
        let mut k = 0usize;
        let mut any = false;
        for (q, d) in vertical.iter().enumerate() {
            if *d == NO_SOURCE {
                continue;
            }
            let qf = q as f64;
            let fq = *d as f64 * *d as f64;
            let fvq = fq + qf * qf;
            if !any {
                any = true;
                self.v[0] = q as u32;
                self.f[0] = fq;
                self.fv[0] = fvq;
                self.z[0] = f64::NEG_INFINITY;
                self.z[1] = f64::INFINITY;
                continue;
            }
            loop {
                let s = (fvq - self.fv[k]) / (2.0 * (qf - self.v[k] as f64));
                // z[0] is −∞, so this stops at k = 0 at the latest.
                if k > 0 && s <= self.z[k] {
                    k -= 1;
                    continue;
                }
                k += 1;
                self.v[k] = q as u32;
                self.f[k] = fq;
                self.fv[k] = fvq;
                self.z[k] = s;
                self.z[k + 1] = f64::INFINITY;
                break;
            }
        }
        if !any {
            out.fill(f64::INFINITY);
            return;
        }
        let mut k = 0usize;
        for (q, o) in out.iter_mut().enumerate() {
            let qf = q as f64;
            while self.z[k + 1] < qf {
                k += 1;
            }
            let d = qf - self.v[k] as f64;
            *o = d * d + self.f[k];
        }
    }
}

/// Marcher cell flags, one byte per padded cell.
const KNOWN: u8 = 1;
/// On the negative side of the contour (signed distances only).
const NEG: u8 = 4;
/// Padding around the grid: never known, never updated.
const BORDER: u8 = 8;
/// Padding cells on each side: the second-order stencil reaches two cells out.
const PAD: usize = 2;

/// Trial-band buckets per cell of distance. A cell's value exceeds its newest known neighbour's
/// by at most one cell, so the queue's ring of [`queue::RING`] buckets (4 cells ahead) holds
/// every push and buckets stay small (a few hundred cells on a 1000 x 1000 grid).
const TRIAL_BUCKETS_PER_CELL: f64 = 256.0;

/// The fast marcher on a grid padded by [`PAD`] cells of [`BORDER`], so neighbour offsets
/// (±1, ±stride, twice those) need no bounds tests.
struct Marcher {
    width: usize,
    height: usize,
    stride: usize,
    t: Vec<f64>,
    flags: Vec<u8>,
    /// Trial cells keyed by (value, padded index); stale entries (the cell got a smaller value
    /// later, or is known) are skipped when popped.
    trial: BucketQueue,
}

impl Marcher {
    fn new(width: usize, height: usize) -> Self {
        let stride = width + 2 * PAD;
        let n = stride * (height + 2 * PAD);
        let mut flags = vec![BORDER; n];
        for y in 0..height {
            let i = (y + PAD) * stride + PAD;
            flags[i..i + width].fill(0);
        }
        Self {
            width,
            height,
            stride,
            t: vec![f64::INFINITY; n],
            flags,
            trial: BucketQueue::new(TRIAL_BUCKETS_PER_CELL),
        }
    }

    #[inline]
    fn index(&self, x: usize, y: usize) -> usize {
        (y + PAD) * self.stride + x + PAD
    }

    fn freeze(&mut self, i: usize, t: f64) {
        self.t[i] = t;
        self.flags[i] |= KNOWN;
    }

    /// The known value of cell `j` as seen from a cell with flags `fi`, infinity when `j` is
    /// not known. A cell across the contour counts as negative, so the second-order stencil
    /// extrapolates through the interface as scikit-fmm does.
    #[inline(always)]
    fn seen(&self, j: usize, fi: u8) -> f64 {
        let fj = self.flags[j];
        if fj & KNOWN == 0 {
            f64::INFINITY
        } else if (fj ^ fi) & NEG != 0 {
            -self.t[j]
        } else {
            self.t[j]
        }
    }

    /// The upwind quadratic coefficients of one axis (`step` 1 or the stride), with its
    /// nearest known value; `None` when neither side is known.
    #[inline(always)]
    fn axis<const SECOND: bool>(&self, i: usize, step: usize, fi: u8) -> Option<(f64, [f64; 3])> {
        let lo = self.seen(i - step, fi);
        let hi = self.seen(i + step, fi);
        // The smaller side; the lower one on a tie.
        let (t1, far) = if hi < lo {
            (hi, i + 2 * step)
        } else {
            (lo, i - 2 * step)
        };
        if t1 == f64::INFINITY {
            return None;
        }
        if SECOND {
            let t2 = self.seen(far, fi);
            if t2 != f64::INFINITY && t2.abs() <= t1 {
                // ((3T − 4T1 + T2) / 2)² = 9/4 T² − 3/2 (4T1 − T2) T + (4T1 − T2)²/4
                let m = 4.0 * t1 - t2;
                return Some((t1, [2.25, -1.5 * m, m * m / 4.0]));
            }
        }
        // (T − T1)²
        Some((t1, [1.0, -2.0 * t1, t1 * t1]))
    }

    #[inline(always)]
    fn solve<const SECOND: bool>(&self, i: usize) -> f64 {
        let fi = self.flags[i];
        let ax = self.axis::<SECOND>(i, 1, fi);
        let ay = self.axis::<SECOND>(i, self.stride, fi);
        let quad = |a: f64, b: f64, c: f64| -> Option<f64> {
            let disc = b * b - 4.0 * a * (c - 1.0);
            (disc >= 0.0).then(|| (-b + disc.sqrt()) / (2.0 * a))
        };
        let one = |(t1, q): (f64, [f64; 3])| quad(q[0], q[1], q[2]).unwrap_or(t1 + 1.0).min(t1 + 1.0);
        match (ax, ay) {
            (Some(a), Some(b)) => {
                let tmin = a.0.min(b.0);
                // Both axes are upwind only if the solution exceeds both known values.
                let sol = match quad(a.1[0] + b.1[0], a.1[1] + b.1[1], a.1[2] + b.1[2]) {
                    Some(t) if t >= a.0.max(b.0) => t,
                    _ => one(if a.0 <= b.0 { a } else { b }),
                };
                sol.min(tmin + 1.0)
            }
            (Some(a), None) | (None, Some(a)) => one(a),
            (None, None) => f64::INFINITY,
        }
    }

    #[inline(always)]
    fn update_neighbours<const SECOND: bool>(&mut self, i: usize) {
        for j in [i - 1, i + 1, i - self.stride, i + self.stride] {
            let f = self.flags[j];
            if f & (KNOWN | BORDER) != 0 {
                continue;
            }
            let t = self.solve::<SECOND>(j);
            if t < self.t[j] {
                // Values only decrease, so an older entry of `j` pops after this one and finds
                // `j` known: lazy deletion gives the same order as a decrease-key heap.
                self.t[j] = t;
                self.trial.push(queue::key(t, j as u64));
            }
        }
    }

    fn run(&mut self, order: FmmOrder) {
        match order {
            FmmOrder::First => self.run_order::<false>(),
            FmmOrder::Second => self.run_order::<true>(),
        }
    }

    fn run_order<const SECOND: bool>(&mut self) {
        for i in 0..self.t.len() {
            if self.flags[i] & KNOWN != 0 {
                self.update_neighbours::<SECOND>(i);
            }
        }
        // An entry is current while its cell is a trial cell holding the entry's value; a
        // cell's value only decreases, so a stale entry never becomes current again.
        while let Some(k) = self.trial.pop_live(|k| {
            let i = queue::tie(k) as usize;
            self.flags[i] & KNOWN == 0 && self.t[i] == queue::priority(k)
        }) {
            let i = queue::tie(k) as usize;
            if self.flags[i] & KNOWN != 0 {
                continue; // stale
            }
            self.flags[i] |= KNOWN;
            self.update_neighbours::<SECOND>(i);
        }
    }

    /// The marched values without the padding, row-major; negated on the negative side.
    fn into_cells(self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.width * self.height);
        for y in 0..self.height {
            let i = self.index(0, y);
            let (t, f) = (&self.t[i..i + self.width], &self.flags[i..i + self.width]);
            out.extend(t.iter().zip(f).map(|(t, f)| if f & NEG != 0 { -*t } else { *t }));
        }
        out
    }
}

/// Fast-marching distance, in cells, from the `source` cell centres (value 0 there).
/// Infinity everywhere when there is no source.
pub fn fmm_from_sources(sources: &[bool], width: usize, height: usize, order: FmmOrder) -> Vec<f64> {
    assert_eq!(sources.len(), width * height, "sources must be width x height");
    let mut m = Marcher::new(width, height);
    for y in 0..height {
        for x in 0..width {
            if sources[y * width + x] {
                let i = m.index(x, y);
                m.freeze(i, 0.0);
            }
        }
    }
    m.run(order);
    m.into_cells()
}

/// Signed distance to the zero contour of `phi` (cells as unit spacing), negative where `phi`
/// is negative: scikit-fmm's `distance(phi, dx=1, order)`. Cells next to a sign change are
/// initialised by linear interpolation of `phi` along each axis, combined as
/// `1/√(Σ 1/dᵢ²)`, exactly as scikit-fmm does; the rest is marched.
pub fn signed_distance_fmm(
    phi: &[f64],
    width: usize,
    height: usize,
    order: FmmOrder,
) -> Result<Vec<f64>, DistanceError> {
    if phi.len() != width * height {
        return Err(DistanceError::SizeMismatch {
            len: phi.len(),
            width,
            height,
        });
    }
    if let Some((index, value)) = phi.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(DistanceError::NotFinite { index, value: *value });
    }
    let mut m = Marcher::new(width, height);
    let mut any = false;
    for y in 0..height {
        let row = y * width;
        for x in 0..width {
            let i = row + x;
            let p = phi[i];
            let pi = m.index(x, y);
            if p < 0.0 {
                m.flags[pi] |= NEG;
            }
            if p == 0.0 {
                m.freeze(pi, 0.0);
                any = true;
                continue;
            }
            let pos = p > 0.0;
            // Fraction of the way to the contour towards a neighbour across it.
            let cut = |q: f64| {
                if (q > 0.0) != pos || q == 0.0 {
                    p / (p - q)
                } else {
                    f64::INFINITY
                }
            };
            let mut bx = f64::INFINITY;
            if x > 0 {
                bx = bx.min(cut(phi[i - 1]));
            }
            if x + 1 < width {
                bx = bx.min(cut(phi[i + 1]));
            }
            let mut by = f64::INFINITY;
            if y > 0 {
                by = by.min(cut(phi[i - width]));
            }
            if y + 1 < height {
                by = by.min(cut(phi[i + width]));
            }
            if bx == f64::INFINITY && by == f64::INFINITY {
                continue;
            }
            let mut inv_sq = 0.0;
            for b in [bx, by] {
                if b.is_finite() {
                    inv_sq += 1.0 / (b * b);
                }
            }
            if inv_sq > 0.0 {
                m.freeze(pi, 1.0 / inv_sq.sqrt());
                any = true;
            }
        }
    }
    if !any {
        return Err(DistanceError::NoContour);
    }
    m.run(order);
    Ok(m.into_cells())
}

/// Distance from every cell to the nearest obstacle, in meters, with the map's geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceField {
    limits: MapLimits,
    dist_m: Vec<f64>,
}

impl DistanceField {
    /// Computes the field of `grid`, where `is_obstacle` says which states count as obstacles
    /// (the planner passes its unknown-cell policy through it).
    pub fn from_grid(grid: &OccupancyGrid, method: DistanceMethod, is_obstacle: impl Fn(CellState) -> bool) -> Self {
        let sources: Vec<bool> = grid.cells().iter().map(|s| is_obstacle(*s)).collect();
        let (w, h) = (grid.width(), grid.height());
        let r = grid.resolution_m();
        let mut dist_m = match method {
            DistanceMethod::Edt => {
                let mut d = vec![0.0; w * h];
                edt_into(&sources, w, h, r, &mut d);
                return Self {
                    limits: *grid.limits(),
                    dist_m: d,
                };
            }
            DistanceMethod::Fmm1 => fmm_from_sources(&sources, w, h, FmmOrder::First),
            DistanceMethod::Fmm2 => fmm_from_sources(&sources, w, h, FmmOrder::Second),
        };
        for v in &mut dist_m {
            *v *= r;
        }
        Self {
            limits: *grid.limits(),
            dist_m,
        }
    }

    pub fn limits(&self) -> &MapLimits {
        &self.limits
    }

    /// Distances in meters, in grid storage order.
    pub fn values_m(&self) -> &[f64] {
        &self.dist_m
    }

    pub fn get(&self, c: Cell) -> Option<f64> {
        self.limits.index(c).map(|i| self.dist_m[i])
    }

    /// The distance of the cell containing a world point, `None` outside the map.
    pub fn at(&self, p: Point2<f64>) -> Option<f64> {
        self.limits.cell_of(p).and_then(|c| self.get(c))
    }

    /// The largest finite distance on the map (0 when there is none).
    pub fn max_finite_m(&self) -> f64 {
        self.dist_m
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_force(sources: &[bool], w: usize, h: usize) -> Vec<f64> {
        let pts: Vec<(f64, f64)> = (0..w * h)
            .filter(|i| sources[*i])
            .map(|i| ((i % w) as f64, (i / w) as f64))
            .collect();
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                pts.iter()
                    .map(|(px, py)| (x - px).hypot(y - py))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    #[test]
    fn edt_single_source_and_empty() {
        let (w, h) = (7, 5);
        let mut s = vec![false; w * h];
        assert!(edt_cells(&s, w, h).iter().all(|v| v.is_infinite()));
        s[2 * w + 3] = true;
        let d = edt_cells(&s, w, h);
        assert_eq!(d[2 * w + 3], 0.0);
        assert_eq!(d[2 * w + 4], 1.0);
        assert!((d[0] - 13f64.sqrt()).abs() < 1e-12);
        assert!((d[4 * w + 6] - 13f64.sqrt()).abs() < 1e-12);
    }

    /// Exact distance to a disc of radius `r` centred at `(cx, cy)`, sampled at cell centres.
    fn circle_phi(n: usize, cx: f64, cy: f64, r: f64) -> Vec<f64> {
        (0..n * n)
            .map(|i| ((i % n) as f64 - cx).hypot((i / n) as f64 - cy) - r)
            .collect()
    }

    fn max_error_outside(phi: &[f64], d: &[f64]) -> f64 {
        phi.iter()
            .zip(d)
            .filter(|(p, _)| **p > 0.0)
            .map(|(p, d)| (p - d).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn fmm_circle_errors_match_scikit_fmm_orders() {
        // An off-grid centre so the contour cuts cells at all phases.
        let n = 161;
        let phi = circle_phi(n, 80.3, 79.6, 20.25);
        let e1 = max_error_outside(&phi, &signed_distance_fmm(&phi, n, n, FmmOrder::First).unwrap());
        let e2 = max_error_outside(&phi, &signed_distance_fmm(&phi, n, n, FmmOrder::Second).unwrap());
        // scikit-fmm 2025.6 reaches 0.64 (first order) and 0.18 cell (second order) here.
        eprintln!("circle: first-order max error {e1}, second-order {e2}");
        assert!(e1 < 0.7, "first-order max error {e1}");
        assert!(e2 < 0.2, "second-order max error {e2}");
        assert!(e2 < e1, "second order ({e2}) should beat first order ({e1})");
        // Inside the disc the distance is negative.
        let d = signed_distance_fmm(&phi, n, n, FmmOrder::Second).unwrap();
        assert!(d[80 * n + 80] < -19.0);
    }

    #[test]
    fn fmm_from_sources_is_close_to_exact() {
        let n = 64;
        let s: Vec<bool> = (0..n * n)
            .map(|i| {
                let (x, y) = ((i % n) as f64, (i / n) as f64);
                (x - 30.0).hypot(y - 33.0) <= 6.0 || (x > 50.0 && y < 10.0)
            })
            .collect();
        let exact = edt_cells(&s, n, n);
        for (order, tol) in [(FmmOrder::First, 1.0), (FmmOrder::Second, 0.8)] {
            let d = fmm_from_sources(&s, n, n, order);
            let err = d.iter().zip(&exact).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            eprintln!("{order:?} from sources: max error {err}");
            assert!(err < tol, "{order:?} max error {err}");
            assert!(d.iter().zip(&s).all(|(d, s)| !*s || *d == 0.0));
        }
    }

    #[test]
    fn edt_long_rows_match_brute_force() {
        // Rows far longer than the proptest grids, with sources near both ends and none in the
        // middle rows' columns, so envelopes span hundreds of cells.
        let (w, h) = (700, 5);
        let mut s = vec![false; w * h];
        s[3] = true;
        s[4 * w + 650] = true;
        s[2 * w + 351] = true;
        let d = edt_cells(&s, w, h);
        let b = brute_force(&s, w, h);
        for (i, (a, b)) in d.iter().zip(&b).enumerate() {
            assert!((a - b).abs() < 1e-9, "cell {i}: {a} vs {b}");
        }
    }

    #[test]
    fn level_set_input_errors() {
        assert_eq!(
            signed_distance_fmm(&[1.0; 5], 2, 2, FmmOrder::First),
            Err(DistanceError::SizeMismatch {
                len: 5,
                width: 2,
                height: 2
            })
        );
        assert_eq!(
            signed_distance_fmm(&[1.0; 4], 2, 2, FmmOrder::First),
            Err(DistanceError::NoContour)
        );
        assert!(matches!(
            signed_distance_fmm(&[1.0, f64::NAN, -1.0, 1.0], 2, 2, FmmOrder::First),
            Err(DistanceError::NotFinite { index: 1, .. })
        ));
    }

    #[test]
    fn field_in_meters_follows_the_obstacle_policy() {
        let mut g = OccupancyGrid::new(MapLimits::new(10, 4, 0.05, 1.0, 2.0), CellState::Free);
        g.set(Cell::new(0, 0), CellState::Occupied);
        g.set(Cell::new(9, 0), CellState::Unknown);
        let f = DistanceField::from_grid(&g, DistanceMethod::Edt, |s| s == CellState::Occupied);
        assert!((f.get(Cell::new(8, 0)).unwrap() - 0.40).abs() < 1e-12);
        let f = DistanceField::from_grid(&g, DistanceMethod::Edt, |s| s != CellState::Free);
        assert!((f.get(Cell::new(8, 0)).unwrap() - 0.05).abs() < 1e-12);
        assert_eq!(f.at(Point2::new(0.0, 0.0)), None);
        assert!((f.max_finite_m() - (0.2f64.powi(2) + 0.15f64.powi(2)).sqrt()).abs() < 1e-12);
    }

    fn sources_strategy() -> impl Strategy<Value = (usize, usize, Vec<bool>)> {
        (1usize..24, 1usize..24).prop_flat_map(|(w, h)| {
            (
                Just(w),
                Just(h),
                proptest::collection::vec(proptest::bool::weighted(0.1), w * h),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn edt_is_exact((w, h, s) in sources_strategy()) {
            let d = edt_cells(&s, w, h);
            let b = brute_force(&s, w, h);
            for (a, b) in d.iter().zip(&b) {
                prop_assert!((a.is_infinite() && b.is_infinite()) || (a - b).abs() < 1e-9, "{a} vs {b}");
            }
        }

        /// |D(a) − D(b)| ≤ |a − b|: for the exact transform between any two cells, for the
        /// marched fields between grid neighbours.
        #[test]
        fn fields_are_one_lipschitz((w, h, s) in sources_strategy(), a in 0usize..576, b in 0usize..576) {
            let n = w * h;
            prop_assume!(s.iter().any(|v| *v));
            let e = edt_cells(&s, w, h);
            let (a, b) = (a % n, b % n);
            let dist = ((a % w) as f64 - (b % w) as f64).hypot((a / w) as f64 - (b / w) as f64);
            prop_assert!((e[a] - e[b]).abs() <= dist + 1e-9);
            for order in [FmmOrder::First, FmmOrder::Second] {
                let d = fmm_from_sources(&s, w, h, order);
                for i in 0..n {
                    if i % w + 1 < w { prop_assert!((d[i] - d[i + 1]).abs() <= 1.0 + 1e-9, "{order:?}"); }
                    if i + w < n { prop_assert!((d[i] - d[i + w]).abs() <= 1.0 + 1e-9, "{order:?}"); }
                }
            }
        }
    }
}
