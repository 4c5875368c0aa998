//! Neighbour search: a cell list (cells of at least the largest cut-off, column-major so a
//! column of the thin layer is contiguous) and a half Verlet list with a skin, rebuilt when any
//! grain has moved more than half the skin since the last build. The list is stored as
//! compressed rows: the pairs (i, j > i) of grain i are `pairs[start[i]..start[i+1]]`, and
//! `rev[rev_start[j]..rev_start[j+1]]` lists, in increasing order, the pairs in which j is the
//! second grain. Both orders are fixed by the grain order alone, never by the thread count.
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
    match period_m {
        Some(l) => {
            if dx > 0.5 * l {
                dx - l
            } else if dx < -0.5 * l {
                dx + l
            } else {
                dx
            }
        }
        None => dx,
    }
}

/// The half Verlet list with its contact history.
#[derive(Debug, Clone, Default)]
pub struct NeighbourList {
    pub pairs: Vec<Pair>,
    pub start: Vec<u32>,
    pub rev_start: Vec<u32>,
    pub rev: Vec<u32>,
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
    cell_start: Vec<u32>,
    cell_grains: Vec<u32>,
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

        self.pairs.clear();
        self.start.clear();
        self.start.push(0);
        for (counts, pairs) in chunks {
            for c in counts {
                let last = *self.start.last().unwrap_or(&0);
                self.start.push(last + c);
            }
            self.pairs.extend_from_slice(&pairs);
        }
        apply_history(&mut self.pairs, &g.id, &old);
        // Reverse index: for each grain, the pairs where it is j, in increasing pair order.
        self.rev_start.clear();
        self.rev_start.resize(n + 1, 0);
        for p in &self.pairs {
            self.rev_start[p.j as usize + 1] += 1;
        }
        for k in 0..n {
            self.rev_start[k + 1] += self.rev_start[k];
        }
        let mut fill: Vec<u32> = self.rev_start[..n].to_vec();
        self.rev.clear();
        self.rev.resize(self.pairs.len(), 0);
        for (k, p) in self.pairs.iter().enumerate() {
            let j = p.j as usize;
            self.rev[fill[j] as usize] = k as u32;
            fill[j] += 1;
        }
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
