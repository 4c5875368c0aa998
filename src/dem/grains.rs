//! Grain state in structure-of-arrays layout. Grains are 2D disks in the (x, z) plane (x along
//! the fault, z across it) carrying the mass and inertia of spheres of the same diameter.
//! Indices change when the engine reorders grains for locality; `id` does not.

use super::{DemError, sphere_mass_kg};
use serde::{Deserialize, Serialize};

/// What a grain belongs to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GrainKind {
    /// A mobile grain of the gouge layer.
    #[default]
    Free,
    /// Glued into the fixed bottom wall.
    BottomWall,
    /// Glued into the rigid top wall.
    TopWall,
}

/// Declares the per-grain fields once and generates from that one list everything that holds
/// or borrows them: [`Grains`] (one `Vec` per field) with its `push` defaults and `permute`, and
/// the crate's views of a contiguous run of grains that the kernels and schedules use:
///
/// - `state` (f64 only): what a kick moves and the contact law reads. Borrowed as [`State`];
///   each thread of the two-thread lockstep keeps a private full-length [`Mirror`] of it and
///   posts its boundary grains' values as one [`StripGrain`] each.
/// - `written`: written in place by a step (forces, rotation). Borrowed mutably in [`Rest`];
///   the lockstep's [`Written`] keeps a copy for a replay.
/// - `read`: read but never written by a step. Borrowed shared in [`Rest`].
/// - `cold`: held and reordered with the grains, never borrowed by a step.
///
/// Each field is `name => short: Type`; the short name is what the kernels call its slice.
macro_rules! declare_grains {
    (
        state { $($(#[$sm:meta])* $s:ident => $ss:ident : f64,)* }
        written { $($(#[$wm:meta])* $w:ident => $ws:ident : $wt:ty,)* }
        read { $($(#[$rm:meta])* $r:ident => $rs:ident : $rt:ty,)* }
        cold { $($(#[$cm:meta])* $c:ident : $ct:ty,)* }
    ) => {
        /// All grains, one array per quantity. Angles and angular velocities are
        /// counter-clockwise in the (x, z) plane. Serialised whole (every field, in the
        /// current order) by a checkpoint.
        #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
        pub struct Grains {
            $($(#[$cm])* pub $c: Vec<$ct>,)*
            $($(#[$sm])* pub $s: Vec<f64>,)*
            $($(#[$wm])* pub $w: Vec<$wt>,)*
            $($(#[$rm])* pub $r: Vec<$rt>,)*
        }

        impl Grains {
            /// One more grain, every field at its default (zero, free).
            fn push_default(&mut self) {
                $(self.$c.push(Default::default());)*
                $(self.$s.push(0.0);)*
                $(self.$w.push(Default::default());)*
                $(self.$r.push(Default::default());)*
            }

            /// Reorders every array so that new index k holds old index `order[k]`.
            pub fn permute(&mut self, order: &[u32]) {
                fn apply<T: Copy>(v: &mut Vec<T>, order: &[u32]) {
                    let new: Vec<T> = order.iter().map(|&o| v[o as usize]).collect();
                    *v = new;
                }
                $(apply(&mut self.$c, order);)*
                $(apply(&mut self.$s, order);)*
                $(apply(&mut self.$w, order);)*
                $(apply(&mut self.$r, order);)*
            }

            /// Whether every per-grain array has one entry per grain (a deserialised state
            /// may not).
            pub fn lengths_agree(&self) -> bool {
                let n = self.id.len();
                true $(&& self.$c.len() == n)* $(&& self.$s.len() == n)*
                    $(&& self.$w.len() == n)* $(&& self.$r.len() == n)*
            }

            /// Feeds the bits of every field of every grain to `f`, field after field in
            /// declaration order: what [`super::integrate::Simulation::state_hash`] hashes.
            pub fn for_each_bits(&self, mut f: impl FnMut(u64)) {
                $(self.$c.iter().for_each(|v| f(v.bits()));)*
                $(self.$s.iter().for_each(|v| f(v.bits()));)*
                $(self.$w.iter().for_each(|v| f(v.bits()));)*
                $(self.$r.iter().for_each(|v| f(v.bits()));)*
            }

            /// The state, written and read slices of every grain.
            pub(crate) fn slices(&mut self) -> (State<'_>, Rest<'_>) {
                (
                    State { $($ss: &mut self.$s,)* },
                    Rest { $($ws: &mut self.$w,)* $($rs: &self.$r,)* },
                )
            }
        }

        /// The `state` fields of a run of grains (see [`declare_grains`]): a window's own, or a
        /// lockstep thread's mirror of them.
        pub(crate) struct State<'a> {
            $(pub $ss: &'a mut [f64],)*
        }

        impl<'a> State<'a> {
            /// The grains before local index `m`, and those from it on.
            pub fn split_at(self, m: usize) -> (State<'a>, State<'a>) {
                $(let $ss = self.$ss.split_at_mut(m);)*
                (State { $($ss: $ss.0,)* }, State { $($ss: $ss.1,)* })
            }

            pub fn reborrow(&mut self) -> State<'_> {
                State { $($ss: &mut *self.$ss,)* }
            }
        }

        /// The `written` and `read` fields of a run of grains (see [`declare_grains`]).
        pub(crate) struct Rest<'a> {
            $(pub $ws: &'a mut [$wt],)*
            $(pub $rs: &'a [$rt],)*
        }

        impl<'a> Rest<'a> {
            /// The grains before local index `m`, and those from it on.
            pub fn split_at(self, m: usize) -> (Rest<'a>, Rest<'a>) {
                $(let $ws = self.$ws.split_at_mut(m);)*
                $(let $rs = self.$rs.split_at(m);)*
                (
                    Rest { $($ws: $ws.0,)* $($rs: $rs.0,)* },
                    Rest { $($ws: $ws.1,)* $($rs: $rs.1,)* },
                )
            }

            pub fn reborrow(&mut self) -> Rest<'_> {
                Rest { $($ws: &mut *self.$ws,)* $($rs: self.$rs,)* }
            }
        }

        /// One grain's `state` fields, in declaration order: what crosses between the lockstep's
        /// threads for each grain of a strip.
        pub(crate) type StripGrain = [f64; STATE_FIELDS];

        /// How many `state` fields there are.
        pub(crate) const STATE_FIELDS: usize = [$(stringify!($s),)*].len();

        /// A full-length private copy of the `state` fields (a lockstep thread's mirror).
        #[derive(Debug, Clone, Default)]
        pub(crate) struct Mirror {
            $(pub $ss: Vec<f64>,)*
        }

        impl Mirror {
            /// Makes a copy of `g`'s state again, in the arrays it already has.
            pub fn copy_of(&mut self, g: &Grains) {
                $(self.$ss.clone_from(&g.$s);)*
            }

            /// Grains `lo..hi`'s state, for a kick.
            pub fn state(&mut self, lo: usize, hi: usize) -> State<'_> {
                State { $($ss: &mut self.$ss[lo..hi],)* }
            }

            /// Grain `g`'s state.
            #[inline(always)]
            pub fn get(&self, g: usize) -> StripGrain {
                [$(self.$ss[g],)*]
            }

            /// Sets grain `g`'s state.
            #[inline(always)]
            pub fn set(&mut self, g: usize, v: StripGrain) {
                [$(self.$ss[g],)*] = v;
            }

            /// Grains `range`'s state into `g`'s arrays.
            pub fn write_back(&self, g: &mut Grains, range: std::ops::Range<usize>) {
                $(g.$s[range.clone()].copy_from_slice(&self.$ss[range.clone()]);)*
            }
        }

        /// A copy of the `written` fields, to restore them.
        #[derive(Debug, Clone, Default)]
        pub(crate) struct Written {
            $($ws: Vec<$wt>,)*
        }

        impl Written {
            pub fn save(&mut self, g: &Grains) {
                $(self.$ws.clear(); self.$ws.extend_from_slice(&g.$w);)*
            }

            pub fn restore(&self, g: &mut Grains) {
                $(g.$w.copy_from_slice(&self.$ws);)*
            }
        }

        /// Raw pointers to the `state` and `written` arrays of every grain and shared borrows
        /// of the `read` ones, for schedules whose threads each write their own grains of the
        /// same arrays for longer than one scoped borrow.
        pub(crate) struct GrainPtrs<'a> {
            n: usize,
            $($ss: *mut f64,)*
            $($ws: *mut $wt,)*
            $(pub $rs: &'a [$rt],)*
            _borrow: std::marker::PhantomData<&'a mut ()>,
        }

        impl<'a> GrainPtrs<'a> {
            pub fn new(g: &'a mut Grains) -> GrainPtrs<'a> {
                GrainPtrs {
                    n: g.len(),
                    $($ss: g.$s.as_mut_ptr(),)*
                    $($ws: g.$w.as_mut_ptr(),)*
                    $($rs: &g.$r,)*
                    _borrow: std::marker::PhantomData,
                }
            }

            /// Grains `lo..hi`'s slices.
            ///
            /// # Safety
            /// No other live slices (on any thread) of these arrays overlap `lo..hi` while these
            /// are alive.
            pub unsafe fn slices(&self, lo: usize, hi: usize) -> (State<'_>, Rest<'_>) {
                assert!(lo <= hi && hi <= self.n);
                let m = hi - lo;
                // SAFETY: in bounds (above), and exclusive by the caller's guarantee.
                unsafe {
                    (
                        State { $($ss: std::slice::from_raw_parts_mut(self.$ss.add(lo), m),)* },
                        Rest {
                            $($ws: std::slice::from_raw_parts_mut(self.$ws.add(lo), m),)*
                            $($rs: &self.$rs[lo..hi],)*
                        },
                    )
                }
            }
        }
    };
}

declare_grains! {
    state {
        x_m => x: f64,
        z_m => z: f64,
        vx_m_s => vx: f64,
        vz_m_s => vz: f64,
        omega_rad_s => om: f64,
    }
    written {
        rotation_rad => rot: f64,
        /// Sum of contact forces and torques of the last force evaluation.
        fx_n => fx: f64,
        fz_n => fz: f64,
        torque_n_m => tq: f64,
    }
    read {
        radius_m => r: f64,
        inv_mass_1_kg => im: f64,
        inv_inertia_1_kg_m2 => ii: f64,
        /// External (non-contact) force on each grain, added when the contact sums are turned
        /// into forces (N): the fluid drag of the coupled surrogate. Zero unless a caller sets
        /// it; reordered with the grains.
        ext_fx_n => ext_x: f64,
        ext_fz_n => ext_z: f64,
        kind => kind: GrainKind,
    }
    cold {
        /// Stable identity (survives reordering; names grains in errors and files).
        id: u32,
        mass_kg: f64,
    }
}

/// A per-grain field's value as 64 bits, for the state hash.
trait Bits {
    fn bits(&self) -> u64;
}

impl Bits for f64 {
    fn bits(&self) -> u64 {
        self.to_bits()
    }
}

impl Bits for u32 {
    fn bits(&self) -> u64 {
        u64::from(*self)
    }
}

impl Bits for GrainKind {
    fn bits(&self) -> u64 {
        *self as u64
    }
}

impl Grains {
    pub fn new() -> Grains {
        Grains::default()
    }

    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Adds a grain at rest with sphere mass and inertia from `density_kg_m3`; returns its id.
    pub fn push(
        &mut self,
        kind: GrainKind,
        x_m: f64,
        z_m: f64,
        radius_m: f64,
        density_kg_m3: f64,
    ) -> u32 {
        let id = self.id.len() as u32;
        self.push_with_id(id, kind, x_m, z_m, radius_m, density_kg_m3);
        id
    }

    /// Adds a grain at rest with a given id (ids must stay unique; see [`Grains::validate`]).
    pub fn push_with_id(
        &mut self,
        id: u32,
        kind: GrainKind,
        x_m: f64,
        z_m: f64,
        radius_m: f64,
        density_kg_m3: f64,
    ) {
        let m = sphere_mass_kg(density_kg_m3, radius_m);
        let inertia = 0.4 * m * radius_m * radius_m;
        self.push_default();
        let k = self.len() - 1;
        self.id[k] = id;
        self.kind[k] = kind;
        self.x_m[k] = x_m;
        self.z_m[k] = z_m;
        self.radius_m[k] = radius_m;
        self.mass_kg[k] = m;
        self.inv_mass_1_kg[k] = 1.0 / m;
        self.inv_inertia_1_kg_m2[k] = 1.0 / inertia;
    }

    /// The current index of the grain with this id.
    pub fn index_of(&self, id: u32) -> Option<usize> {
        self.id.iter().position(|&g| g == id)
    }

    /// Checks that every number a user can set is finite, radii and masses positive and ids
    /// unique.
    pub fn validate(&self) -> Result<(), DemError> {
        let mut ids = self.id.clone();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(DemError::Setup(format!("two grains share the id {}", w[0])));
        }
        for i in 0..self.len() {
            let fields: [(&'static str, f64); 7] = [
                ("x_m", self.x_m[i]),
                ("z_m", self.z_m[i]),
                ("vx_m_s", self.vx_m_s[i]),
                ("vz_m_s", self.vz_m_s[i]),
                ("rotation_rad", self.rotation_rad[i]),
                ("omega_rad_s", self.omega_rad_s[i]),
                ("radius_m", self.radius_m[i]),
            ];
            for (field, value) in fields {
                if !value.is_finite() {
                    return Err(DemError::NonFiniteInput {
                        grain: self.id[i],
                        field,
                        value,
                    });
                }
            }
            if !(self.mass_kg[i].is_finite() && self.mass_kg[i] > 0.0) {
                return Err(DemError::NonFiniteInput {
                    grain: self.id[i],
                    field: "mass_kg (from the density and radius)",
                    value: self.mass_kg[i],
                });
            }
            if self.radius_m[i] <= 0.0 {
                return Err(DemError::BadParameter {
                    field: "radius_m",
                    value: self.radius_m[i],
                    allowed: format!("grain {}: the radius must be > 0", self.id[i]),
                });
            }
        }
        Ok(())
    }

    /// Kinetic energy, translational plus rotational, of the free grains (J).
    pub fn kinetic_energy_j(&self) -> f64 {
        (0..self.len())
            .filter(|&i| self.kind[i] == GrainKind::Free)
            .map(|i| {
                0.5 * self.mass_kg[i]
                    * (self.vx_m_s[i] * self.vx_m_s[i] + self.vz_m_s[i] * self.vz_m_s[i])
                    + 0.5 * self.omega_rad_s[i] * self.omega_rad_s[i] / self.inv_inertia_1_kg_m2[i]
            })
            .sum()
    }

    /// Total linear momentum of the free grains (kg m/s).
    pub fn momentum_kg_m_s(&self) -> [f64; 2] {
        let mut p = [0.0; 2];
        for i in 0..self.len() {
            if self.kind[i] == GrainKind::Free {
                p[0] += self.mass_kg[i] * self.vx_m_s[i];
                p[1] += self.mass_kg[i] * self.vz_m_s[i];
            }
        }
        p
    }

    /// Number of grains of each kind: (free, bottom wall, top wall).
    pub fn counts(&self) -> (usize, usize, usize) {
        let mut c = (0, 0, 0);
        for k in &self.kind {
            match k {
                GrainKind::Free => c.0 += 1,
                GrainKind::BottomWall => c.1 += 1,
                GrainKind::TopWall => c.2 += 1,
            }
        }
        c
    }
}
