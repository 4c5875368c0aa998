//! Neighbour search: a cell list (cells of at least the largest cut-off, column-major so a
//! column of the thin layer is contiguous) and a half Verlet list with a skin, rebuilt when any
//! grain has moved more than half the skin since the last build. Each build finds the pairs
//! (i, j > i) row by row (increasing i, then j), then splits the grains into a fixed, even
//! number of contiguous [`Blocks`] and stores the pairs grouped by the block that owns them
//! (see [`Blocks`] for the rule and why). Both the pair order and the blocks are fixed by the
//! grain order and positions alone, never by the thread count.
//!
//! Contact history survives rebuilds and reorderings: it is carried over by the pair of grain
//! ids, not by index.

use super::contact::Pair;
use super::grains::{GrainKind, Grains};
use rayon::prelude::*;

/// Grains per parallel task when building the list.
const BUILD_CHUNK: usize = 512;

/// The cell grid of one build.
#[derive(Debug, Clone, Copy)]
struct Grid {
    x0: f64,
    z0: f64,
    cell_x: f64,
    cell_z: f64,
    nx: usize,
    nz: usize,
    periodic: bool,
}

impl Grid {
    fn new(g: &Grains, period_m: Option<f64>, cutoff_m: f64) -> Grid {
        let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..g.len() {
            zmin = zmin.min(g.z_m[i]);
            zmax = zmax.max(g.z_m[i]);
            xmin = xmin.min(g.x_m[i]);
            xmax = xmax.max(g.x_m[i]);
        }
        if g.is_empty() {
            (zmin, zmax, xmin, xmax) = (0.0, 0.0, 0.0, 0.0);
        }
        let cells = |extent: f64| ((extent / cutoff_m).floor() as usize).clamp(1, 1 << 20);
        let nz = cells(zmax - zmin);
        let (x0, nx, cell_x, periodic) = match period_m {
            Some(l) => {
                let nx = cells(l);
                (0.0, nx, l / nx as f64, true)
            }
            None => {
                let nx = cells(xmax - xmin);
                (xmin, nx, ((xmax - xmin) / nx as f64).max(cutoff_m), false)
            }
        };
        Grid {
            x0,
            z0: zmin,
            cell_x,
            cell_z: ((zmax - zmin) / nz as f64).max(cutoff_m),
            nx,
            nz,
            periodic,
        }
    }

    fn coords(&self, x: f64, z: f64) -> (usize, usize) {
        let cx = (((x - self.x0) / self.cell_x).floor().max(0.0) as usize).min(self.nx - 1);
        let cz = (((z - self.z0) / self.cell_z).floor().max(0.0) as usize).min(self.nz - 1);
        (cx, cz)
    }

    fn cell(&self, x: f64, z: f64) -> usize {
        let (cx, cz) = self.coords(x, z);
        cx * self.nz + cz
    }

    /// The distinct neighbour columns of column cx (with periodic wrap), at most three.
    fn columns(&self, cx: usize) -> ([usize; 3], usize) {
        let mut out = [0usize; 3];
        let mut n = 0;
        for d in [-1i64, 0, 1] {
            let c = cx as i64 + d;
            let c = if self.periodic {
                c.rem_euclid(self.nx as i64) as usize
            } else if c < 0 || c >= self.nx as i64 {
                continue;
            } else {
                c as usize
            };
            if !out[..n].contains(&c) {
                out[n] = c;
                n += 1;
            }
        }
        (out, n)
    }
}

/// x_j − x_i reduced to the minimum image.
#[inline(always)]
pub fn min_image(dx: f64, period_m: Option<f64>) -> f64 {
    let (l, half_l) = image_period(period_m);
    min_image_in(dx, l, half_l)
}

/// The period and half period [`min_image_in`] takes for `period_m` (no period: a half period
/// no separation exceeds, so nothing is shifted).
#[inline(always)]
pub fn image_period(period_m: Option<f64>) -> (f64, f64) {
    match period_m {
        Some(l) => (l, 0.5 * l),
        None => (0.0, f64::INFINITY),
    }
}

/// [`min_image`] with the period already unpacked by [`image_period`], for loops that should not
/// branch on the `Option` per element (the compiler then turns the compares into selects).
#[inline(always)]
pub fn min_image_in(dx: f64, l: f64, half_l: f64) -> f64 {
    if dx > half_l {
        dx - l
    } else if dx < -half_l {
        dx + l
    } else {
        dx
    }
}

/// Pairs per block the partition aims at when [`NeighbourList::pairs_per_block`] is left at 0.
/// L = 72 d (≈ 4000 pairs) then has 4 blocks (two tasks per colour phase, one per thread on
/// two threads), L = 384 d (≈ 21 000 pairs) 20.
pub const DEFAULT_PAIRS_PER_BLOCK: usize = 1024;

/// The grains split into `count()` (even, ≥ 2) contiguous index ranges, and the pairs grouped
/// by the block that owns them, so that the contact pass can add each pair's force to both of
/// its grains (Newton's third law) on several threads without two threads ever writing the
/// same grain's sum, and in an order that does not depend on the thread count.
///
/// **Ownership.** With bi, bj the blocks of a pair's grains (i < j, so bi ≤ bj):
/// - bj = bi or bj = bi + 1: block bi owns it ("normal" pair);
/// - bi = 0 and bj = B − 1 (B blocks; the pairs across the periodic seam, since grains are in
///   cell order from x = 0 to x = L): block B − 1 owns it ("seam" pair), which also touches only
///   its own block and the next one, counted round the ring;
/// - anything else (a pair longer than a block, e.g. after grains moved far since the last
///   reordering): a "leftover" pair, owned by no block.
///
/// So the pairs of block b touch only blocks b and b + 1 (mod B). The pass runs in three
/// phases: A, the even blocks (in parallel: blocks 0, 2, 4, … touch 0–1, 2–3, 4–5, …, disjoint
/// sets of grains); B, the odd blocks (1–2, 3–4, …, (B−1)–0, again disjoint); then the leftover
/// pairs, in list order on one thread. Within a phase each grain is touched by at most one
/// block, whose pairs one thread adds in list order. Each grain therefore receives its
/// contributions in one fixed sequence (its block in one phase, its neighbour block in the
/// other, then leftovers), fixed by the list alone; one thread runs the very same phases
/// block after block, so every thread count gives the same bits.
///
/// The block boundaries are placed by pair count (about equal work per block), and the block
/// count is chosen from the pair count alone ([`NeighbourList::pairs_per_block`]), never from
/// the thread count. Correctness never depends on the geometry: a pair that breaks the rule is
/// a leftover, not an error, only slower.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Blocks {
    /// First grain of block b; `grain_start[B]` is the number of grains.
    pub grain_start: Vec<u32>,
    /// Pair ranges: block b's normal pairs are `pairs[seg[2b]..seg[2b+1]]`, its seam pairs
    /// `pairs[seg[2b+1]..seg[2b+2]]` (only the last block has any), the leftover pairs
    /// `pairs[seg[2B]..]`.
    pub seg: Vec<u32>,
}

impl Blocks {
    /// Number of blocks (even; 0 before the first build).
    pub fn count(&self) -> usize {
        self.grain_start.len().saturating_sub(1)
    }

    /// The grain index range of block b.
    pub fn grains(&self, b: usize) -> std::ops::Range<usize> {
        self.grain_start[b] as usize..self.grain_start[b + 1] as usize
    }

    /// Block b's normal pairs (indices into the pair list).
    pub fn normal_pairs(&self, b: usize) -> std::ops::Range<usize> {
        self.seg[2 * b] as usize..self.seg[2 * b + 1] as usize
    }

    /// Block b's seam pairs (indices into the pair list).
    pub fn seam_pairs(&self, b: usize) -> std::ops::Range<usize> {
        self.seg[2 * b + 1] as usize..self.seg[2 * b + 2] as usize
    }

    /// Number of leftover pairs.
    pub fn leftover(&self, n_pairs: usize) -> usize {
        n_pairs - self.seg.last().map_or(0, |&s| s as usize)
    }
}

/// The half Verlet list with its contact history. A checkpoint serialises all of it but the
/// cell sort's scratch, which every build refills: the pair order and blocks fix the
/// summation order, so a restart must continue from this very list, not a rebuilt one.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct NeighbourList {
    /// The pairs, grouped by owning block (see [`Blocks`]), in row order within a group.
    pub pairs: Vec<Pair>,
    /// The block partition of the last build.
    pub blocks: Blocks,
    /// Pairs per block the partition aims at (0: [`DEFAULT_PAIRS_PER_BLOCK`]). Changes speed
    /// only, never results' determinism; small values exist to test many blocks on a small
    /// system.
    pub pairs_per_block: usize,
    ref_x: Vec<f64>,
    ref_z: Vec<f64>,
    /// Grain ids by index at the last build: the history of a pair is keyed by ids, so the
    /// caller may reorder the grains before the next build.
    ids: Vec<u32>,
    pub skin_m: f64,
    /// The smallest grain radius at the last build (m): with the pairs' m_eff, the one number
    /// of the grains' sizes the list keeps.
    pub min_radius_m: f64,
    /// How many times the list has been built.
    pub builds: u64,
    // Scratch of the cell sort, kept to avoid reallocating.
    #[serde(skip)]
    cell_start: Vec<u32>,
    #[serde(skip)]
    cell_grains: Vec<u32>,
    #[serde(skip)]
    cell_of: Vec<u32>,
}

/// Pairs of grains glued into the same wall never interact.
#[inline(always)]
fn excluded(a: GrainKind, b: GrainKind) -> bool {
    a == b && a != GrainKind::Free
}

impl NeighbourList {
    pub fn new(skin_m: f64) -> NeighbourList {
        NeighbourList {
            skin_m,
            ..Default::default()
        }
    }

    /// Checks that a deserialised list fits `n` grains: every pair's indices, the blocks and
    /// the build's reference arrays (`Err` says which part does not).
    pub(crate) fn check_fits(&self, n: usize) -> Result<(), String> {
        if let Some(p) = self
            .pairs
            .iter()
            .find(|p| p.i as usize >= n || p.j as usize >= n)
        {
            return Err(format!("pair ({}, {}) beyond {n} grains", p.i, p.j));
        }
        if [self.ref_x.len(), self.ref_z.len(), self.ids.len()] != [n; 3] {
            return Err(format!("reference positions not of {n} grains"));
        }
        let b = &self.blocks;
        let starts_ok = b.grain_start.windows(2).all(|w| w[0] <= w[1])
            && b.grain_start.last().is_none_or(|&e| e as usize == n);
        let segs_ok = b.seg.windows(2).all(|w| w[0] <= w[1])
            && b.seg.last().is_none_or(|&e| e as usize <= self.pairs.len())
            && (b.grain_start.is_empty() || b.seg.len() == 2 * b.count() + 1);
        if !(starts_ok && segs_ok) {
            return Err("block partition inconsistent with the pairs".to_string());
        }
        Ok(())
    }

    /// The largest cut-off of any pair: two of the largest radius plus the skin (m).
    pub fn cutoff_m(&self, g: &Grains) -> f64 {
        2.0 * g.radius_m.iter().cloned().fold(0.0, f64::max) + self.skin_m
    }

    fn sort_into_cells(&mut self, g: &Grains, grid: &Grid) {
        let ncell = grid.nx * grid.nz;
        self.cell_start.clear();
        self.cell_start.resize(ncell + 1, 0);
        self.cell_of.clear();
        for i in 0..g.len() {
            let c = grid.cell(g.x_m[i], g.z_m[i]);
            self.cell_of.push(c as u32);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..ncell {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        let mut fill: Vec<u32> = self.cell_start[..ncell].to_vec();
        self.cell_grains.clear();
        self.cell_grains.resize(g.len(), 0);
        for i in 0..g.len() {
            let c = self.cell_of[i] as usize;
            self.cell_grains[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
    }

    /// The order that sorts grains by cell (column-major, stable): new index k = old `order[k]`.
    pub fn cell_order(&mut self, g: &Grains, period_m: Option<f64>) -> Vec<u32> {
        let grid = Grid::new(g, period_m, self.cutoff_m(g));
        self.sort_into_cells(g, &grid);
        self.cell_grains.clone()
    }

    /// Rebuilds the list for the grains' current positions, carrying contact history over by
    /// grain id.
    pub fn build(&mut self, g: &Grains, period_m: Option<f64>) {
        // Old history, keyed by (lower id, higher id) (the same number seen from either grain).
        let mut old: Vec<(u64, f64)> = self
            .pairs
            .iter()
            .filter(|p| p.t_m != 0.0)
            .map(|p| (key(self.old_id(p.i), self.old_id(p.j)), p.t_m))
            .collect();
        old.sort_by_key(|e| e.0);

        let cutoff = self.cutoff_m(g);
        let grid = Grid::new(g, period_m, cutoff);
        self.sort_into_cells(g, &grid);
        let skin = self.skin_m;
        let cell_start = &self.cell_start;
        let cell_grains = &self.cell_grains;
        let cell_of = &self.cell_of;
        let n = g.len();
        let chunks: Vec<(Vec<u32>, Vec<Pair>)> = (0..n.div_ceil(BUILD_CHUNK))
            .into_par_iter()
            .map(|c| {
                let lo = c * BUILD_CHUNK;
                let hi = (lo + BUILD_CHUNK).min(n);
                let mut counts = Vec::with_capacity(hi - lo);
                let mut pairs = Vec::with_capacity(4 * (hi - lo));
                #[allow(clippy::needless_range_loop)]
                for i in lo..hi {
                    let before = pairs.len();
                    let cell = cell_of[i] as usize;
                    let (cx, cz) = (cell / grid.nz, cell % grid.nz);
                    let (cols, ncols) = grid.columns(cx);
                    let (xi, zi, ri, ki) = (g.x_m[i], g.z_m[i], g.radius_m[i], g.kind[i]);
                    for &col in &cols[..ncols] {
                        let z_lo = cz.saturating_sub(1);
                        let z_hi = (cz + 1).min(grid.nz - 1);
                        let a = cell_start[col * grid.nz + z_lo] as usize;
                        let b = cell_start[col * grid.nz + z_hi + 1] as usize;
                        for &j in &cell_grains[a..b] {
                            let j = j as usize;
                            if j <= i || excluded(ki, g.kind[j]) {
                                continue;
                            }
                            let dx = min_image(g.x_m[j] - xi, period_m);
                            let dz = g.z_m[j] - zi;
                            let reach = ri + g.radius_m[j] + skin;
                            if dx * dx + dz * dz < reach * reach {
                                let (mi, mj) = (g.mass_kg[i], g.mass_kg[j]);
                                pairs.push(Pair {
                                    i: i as u32,
                                    j: j as u32,
                                    m_eff_kg: mi * mj / (mi + mj),
                                    ..Default::default()
                                });
                            }
                        }
                    }
                    // Sorted by j: the pair order then depends on the grain order only.
                    pairs[before..].sort_unstable_by_key(|p| p.j);
                    counts.push((pairs.len() - before) as u32);
                }
                (counts, pairs)
            })
            .collect();

        let mut row_start: Vec<u32> = Vec::with_capacity(n + 1);
        row_start.push(0);
        let mut rows: Vec<Pair> = Vec::with_capacity(self.pairs.len());
        for (counts, pairs) in chunks {
            for c in counts {
                let last = *row_start.last().unwrap_or(&0);
                row_start.push(last + c);
            }
            rows.extend_from_slice(&pairs);
        }
        apply_history(&mut rows, &g.id, &old);
        let ppb = if self.pairs_per_block == 0 {
            DEFAULT_PAIRS_PER_BLOCK
        } else {
            self.pairs_per_block
        };
        self.blocks = partition(&rows, &row_start, ppb, &mut self.pairs);
        self.ref_x.clone_from(&g.x_m);
        self.ref_z.clone_from(&g.z_m);
        self.ids.clone_from(&g.id);
        self.min_radius_m = g.radius_m.iter().cloned().fold(f64::INFINITY, f64::min);
        self.builds += 1;
    }

    /// The tangential history of every pair that has one, as (id a < id b, t).
    pub fn history(&self) -> Vec<(u32, u32, f64)> {
        self.pairs
            .iter()
            .filter(|p| p.t_m != 0.0)
            .map(|p| {
                let (a, b) = (self.old_id(p.i), self.old_id(p.j));
                (a.min(b), a.max(b), p.t_m)
            })
            .collect()
    }

    /// Sets the history of the current pairs from (id a, id b, t) entries; entries of pairs
    /// not in the list are ignored (they are not in contact).
    pub fn set_history(&mut self, g: &Grains, entries: &[(u32, u32, f64)]) {
        let mut old: Vec<(u64, f64)> = entries.iter().map(|&(a, b, t)| (key(a, b), t)).collect();
        old.sort_by_key(|e| e.0);
        apply_history(&mut self.pairs, &g.id, &old);
    }

    fn old_id(&self, index: u32) -> u32 {
        self.ids[index as usize]
    }

    /// Largest squared displacement of any grain since the last build (m²).
    pub fn max_displacement2_m2(&self, g: &Grains, period_m: Option<f64>) -> f64 {
        (0..g.len())
            .into_par_iter()
            .with_min_len(2048)
            .map(|i| {
                let dx = min_image(g.x_m[i] - self.ref_x[i], period_m);
                let dz = g.z_m[i] - self.ref_z[i];
                dx * dx + dz * dz
            })
            .reduce(
                || 0.0,
                |a: f64, b: f64| if b > a || b.is_nan() { b } else { a },
            )
    }

    /// The pairs (mutable), the blocks and the positions at the last build, borrowed together.
    pub fn parts(&mut self) -> (&mut [Pair], &Blocks, &[f64], &[f64]) {
        (&mut self.pairs, &self.blocks, &self.ref_x, &self.ref_z)
    }

    /// The positions at the last build (empty before the first).
    pub fn reference_positions(&self) -> (&[f64], &[f64]) {
        (&self.ref_x, &self.ref_z)
    }

    /// Whether the list must be rebuilt: some grain moved more than half the skin.
    pub fn needs_rebuild(&self, g: &Grains, period_m: Option<f64>) -> bool {
        if self.ref_x.len() != g.len() {
            return true;
        }
        let d2 = self.max_displacement2_m2(g, period_m);
        d2.is_nan() || d2 > 0.25 * self.skin_m * self.skin_m
    }
}

/// Splits the grains into blocks of about `pairs_per_block` pairs each (an even number of
/// blocks, at least 2) and writes the pairs `rows` (in row order, `row_start` the first pair of
/// each grain) into `out` grouped by owner: block 0's normal pairs, its seam pairs, block 1's,
/// …, then the leftover pairs, each group in row order (see [`Blocks`]).
fn partition(
    rows: &[Pair],
    row_start: &[u32],
    pairs_per_block: usize,
    out: &mut Vec<Pair>,
) -> Blocks {
    let n_grains = row_start.len() - 1;
    let n_pairs = rows.len();
    // Rounded to the nearest: L = 72 d's ≈ 4000 pairs make 4 blocks at 1024 per block.
    let ppb = pairs_per_block.max(1);
    let half = ((n_pairs + ppb) / (2 * ppb)).max(1);
    let nb = 2 * half;
    // Boundary b: the first grain whose row starts at or after b/nb of the pairs.
    let mut grain_start: Vec<u32> = (0..=nb)
        .map(|b| {
            if b == nb {
                n_grains as u32
            } else {
                let target = (b * n_pairs / nb) as u32;
                row_start[..n_grains].partition_point(|&s| s < target) as u32
            }
        })
        .collect();
    grain_start[0] = 0;
    let mut block_of = vec![0u32; n_grains];
    for b in 0..nb {
        for k in grain_start[b]..grain_start[b + 1] {
            block_of[k as usize] = b as u32;
        }
    }
    // Group of each pair: 2 owner + (1 if seam); 2 nb for leftovers.
    let group = |p: &Pair| -> usize {
        let (bi, bj) = (
            block_of[p.i as usize] as usize,
            block_of[p.j as usize] as usize,
        );
        if bj == bi || bj == bi + 1 {
            2 * bi
        } else if bi == 0 && bj == nb - 1 {
            2 * (nb - 1) + 1
        } else {
            2 * nb
        }
    };
    let mut seg = vec![0u32; 2 * nb + 2];
    for p in rows {
        seg[group(p) + 1] += 1;
    }
    for k in 0..2 * nb + 1 {
        seg[k + 1] += seg[k];
    }
    let mut fill: Vec<u32> = seg[..2 * nb + 1].to_vec();
    out.clear();
    out.resize(n_pairs, Pair::default());
    for p in rows {
        let gi = group(p);
        out[fill[gi] as usize] = *p;
        fill[gi] += 1;
    }
    seg.truncate(2 * nb + 1);
    Blocks { grain_start, seg }
}

/// Sets the history of `pairs` from entries sorted by key (lower id, higher id).
fn apply_history(pairs: &mut [Pair], ids: &[u32], old: &[(u64, f64)]) {
    if old.is_empty() {
        return;
    }
    for p in pairs {
        let k = key(ids[p.i as usize], ids[p.j as usize]);
        if let Ok(pos) = old.binary_search_by_key(&k, |e| e.0) {
            p.t_m = old[pos].1;
        }
    }
}

/// The key of the pair of ids {a, b}, whatever their order.
fn key(a: u32, b: u32) -> u64 {
    let (lo, hi) = (a.min(b), a.max(b));
    ((lo as u64) << 32) | hi as u64
}
