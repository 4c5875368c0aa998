//! The walls: rows of glued grains. The bottom wall does not move. The top wall moves as one
//! rigid body (no rotation) of mass Σ m of its grains: in z under the applied normal force
//! (σn L·depth, pushing into the layer), in x under an applied shear force (τ L·depth), at an
//! imposed velocity (shear tests) or not at all (compaction). Its displacement and velocity are
//! integrated with the same velocity-Verlet scheme as the grains and recorded.

use serde::{Deserialize, Serialize};

/// How the top wall moves along the fault (x).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum XDrive {
    /// An applied force in +x (N), e.g. τ L·depth.
    Force { force_n: f64 },
    /// An imposed velocity (m/s).
    Velocity { v_m_s: f64 },
    /// No motion in x.
    Fixed,
}

/// The rigid top wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopWall {
    /// Applied normal force pushing the wall into the layer, along −z (N).
    pub normal_force_n: f64,
    pub x_drive: XDrive,
    /// Σ m of the wall grains (kg), set when the simulation is built.
    pub mass_kg: f64,
    /// Velocity (m/s).
    pub v_m_s: [f64; 2],
    /// Displacement since the simulation started, unwrapped (m).
    pub displacement_m: [f64; 2],
    /// Force the layer exerts on the wall grains in the last evaluation (N).
    pub contact_force_n: [f64; 2],
    /// Acceleration of the last evaluation (m/s²).
    pub accel_m_s2: [f64; 2],
}

impl TopWall {
    pub fn new(normal_force_n: f64, x_drive: XDrive) -> TopWall {
        TopWall {
            normal_force_n,
            x_drive,
            mass_kg: 0.0,
            v_m_s: [0.0; 2],
            displacement_m: [0.0; 2],
            contact_force_n: [0.0; 2],
            accel_m_s2: [0.0; 2],
        }
    }

    /// A wall loaded by stresses on a layer of length `length_m` and out-of-plane `depth_m`:
    /// normal force σn L·depth and shear force τ L·depth.
    pub fn from_stresses(
        normal_stress_pa: f64,
        shear_stress_pa: f64,
        length_m: f64,
        depth_m: f64,
    ) -> TopWall {
        TopWall::new(
            normal_stress_pa * length_m * depth_m,
            XDrive::Force {
                force_n: shear_stress_pa * length_m * depth_m,
            },
        )
    }

    /// Updates the acceleration from the summed contact force and gravity.
    pub(crate) fn set_forces(&mut self, contact_force_n: [f64; 2], gravity_m_s2: [f64; 2]) {
        self.contact_force_n = contact_force_n;
        let inv_m = 1.0 / self.mass_kg;
        let ax = match self.x_drive {
            XDrive::Force { force_n } => (contact_force_n[0] + force_n) * inv_m + gravity_m_s2[0],
            XDrive::Velocity { .. } | XDrive::Fixed => 0.0,
        };
        let az = (contact_force_n[1] - self.normal_force_n) * inv_m + gravity_m_s2[1];
        self.accel_m_s2 = [ax, az];
    }

    /// The half kick, then the drift over `drift_dt_s`; returns this step's shift (m). One
    /// function for the team's caller and both threads of a lockstep run, which must agree
    /// to the bit.
    pub(crate) fn kick_drift(&mut self, half_dt_s: f64, drift_dt_s: f64) -> [f64; 2] {
        self.kick(half_dt_s);
        let shift = [drift_dt_s * self.v_m_s[0], drift_dt_s * self.v_m_s[1]];
        self.displacement_m[0] += shift[0];
        self.displacement_m[1] += shift[1];
        shift
    }

    /// The squared distance the wall has moved since it was at `at_m` (m²).
    pub(crate) fn moved_d2_m2(&self, at_m: [f64; 2]) -> f64 {
        let dx = self.displacement_m[0] - at_m[0];
        let dz = self.displacement_m[1] - at_m[1];
        dx * dx + dz * dz
    }

    /// Half kick of the velocity, honouring the x drive.
    pub(crate) fn kick(&mut self, half_dt_s: f64) {
        self.v_m_s[0] = match self.x_drive {
            XDrive::Force { .. } => self.v_m_s[0] + half_dt_s * self.accel_m_s2[0],
            XDrive::Velocity { v_m_s } => v_m_s,
            XDrive::Fixed => 0.0,
        };
        self.v_m_s[1] += half_dt_s * self.accel_m_s2[1];
    }
}

/// One recorded state of the top wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WallSample {
    pub step: u64,
    pub time_s: f64,
    pub displacement_m: [f64; 2],
    pub velocity_m_s: [f64; 2],
    /// Force of the layer on the top wall (N).
    pub contact_force_n: [f64; 2],
}
