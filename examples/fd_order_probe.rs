//! Probe: how the fd rung's failure time converges under the staircase on the L = 384 d scene at
//! the paper's rates (prints a table; not a test).
use faultmargin::model::fd::FiniteDifference;
use faultmargin::model::staircase::Staircase;
use faultmargin::model::{FailureModel, Problem};
use faultmargin::scene::Scene;

fn main() {
    for kpa_min in [20.0, 40.0, 100.0, 200.0] {
        let scene = Scene::builtin_default()
            .with_rate(kpa_min * 1e3 / 60.0)
            .unwrap();
        let p = Problem::from_scene(&scene);
        let exact = Staircase {
            tolerance_rel: 1e-15,
            ..Staircase::default()
        }
        .predict(&p)
        .unwrap();
        println!(
            "{kpa_min} kPa/min: exact t_s = {:.9} (hold {:.3} s)",
            exact.t_fail_s, p.hold_s
        );
        for (cells, steps) in [(16, 25), (32, 50), (64, 100), (128, 200), (256, 400)] {
            let fd = FiniteDifference {
                cells,
                steps_per_diffusion_time: steps,
            };
            let r = fd.predict(&p).unwrap();
            println!(
                "  {cells:4} {steps:4}: err {:+.3e} bound {:.3e}",
                r.t_fail_s - exact.t_fail_s,
                r.t_error_bound_s
            );
        }
    }
}
