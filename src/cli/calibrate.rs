//! `faultmargin calibrate`: the effective P_c (μ) and Kβ of `eq:pfail` from coupled runs already
//! made (`simulate --json` / `sweep --json` rows), per packing and compression, beside the
//! packing's drained P_c where a drained run is among the rows. The model is
//! [`faultmargin::coupled::effective`]; this file reads rows, groups them and prints.

use super::SceneArgs;
use super::output::{self, Align, Table};
use super::simulate::eq_pfail_curve;
use faultmargin::Error;
use faultmargin::coupled::effective::{self, RateFailure};
use faultmargin::coupled::eq_pfail_pa;
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::{ProtocolKind, Scene};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The effective P_c (μ) and Kβ of eq:pfail from coupled runs already made: per packing
/// and compression, the range of P_c = σn − τ/μ for which eq:pfail's band (Kβ 0.05 … 1)
/// holds every rate at once (or how far apart the rates' demands are when none does), the
/// least-squares Kβ, and the packing's drained P_c where a drained run is among the rows.
///
///   faultmargin calibrate --scene configs/paper_L72.toml tests/data/coupled_L72_c1_seed2.jsonl
///
/// (--rate is not used: each row carries its own.)
#[derive(clap::Args, Clone)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// JSON-lines files of coupled runs (`simulate --json`, `sweep --json`), e.g.
    /// tests/data/coupled_L72_c1_seed2.jsonl. Wet runs are grouped by packing seed, compression c and
    /// α (runs with another κ have another lag); drained runs (`--drained`, a drained ramp above
    /// all) and drained continuations (`--drain-from`) of the same packing and c are shown
    /// beside the group as its measured P_c. μ = τ/(σn − P_c) takes σn and τ from the scene.
    #[arg(required = true, value_name = "RUNS.jsonl")]
    pub runs: Vec<PathBuf>,
    /// The band's Kβ bounds, low and high (the paper's 0.05 and 1).
    #[arg(long, num_args = 2, value_names = ["LOW", "HIGH"], default_values_t = [0.05, 1.0])]
    pub k_beta: Vec<f64>,
    /// One JSON object per group on stdout instead of the text.
    #[arg(long)]
    pub json: bool,
    /// Write one fig_effective_seedN_cC.svg per group into this folder: the runs, the band's
    /// two lines from the effective P_c, and the drained P_c.
    #[arg(long, value_name = "DIR")]
    pub svg: Option<PathBuf>,
}

/// The fields of a run's JSON row this command reads ([`faultmargin::coupled::RunResult`]).
#[derive(Debug, Clone, Deserialize)]
struct Row {
    scene: String,
    packing_seed: u64,
    failed: bool,
    #[serde(default)]
    interrupted: bool,
    protocol: Option<ProtocolKind>,
    p_fail_pa: f64,
    p_fail_ramp_pa: f64,
    rate_pa_s: f64,
    time_compression: f64,
    diffusivity_m2_s: f64,
    p_c_pa: f64,
    eq_pfail_kbeta_1_pa: f64,
    drained: bool,
    drained_from_pa: Option<f64>,
    #[serde(default)]
    drain_ramp: bool,
    p_c_drained_range_pa: Option<[f64; 2]>,
    p_c_drained_at_most_pa: Option<f64>,
    /// Where the row came from: "FILE, line N".
    #[serde(skip)]
    at: String,
}

impl Row {
    fn is_wet_failure(&self) -> bool {
        !self.drained && self.drained_from_pa.is_none() && self.failed && !self.interrupted
    }

    /// Rows of one packing under one compression: the drained measurements of a group.
    fn same_packing_and_c(&self, seed: u64, c: f64) -> bool {
        self.packing_seed == seed && self.time_compression.to_bits() == c.to_bits()
    }
}

/// A drained measurement of the group's packing: of the fresh packing (`drained` runs), or of
/// the layer a wet run's holds made (a drained continuation, an upper bound).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum Drained {
    /// A drained ramp: P^b at failure is P_c.
    Ramp { p_c_pa: f64, friction: Option<f64> },
    /// A drained staircase: P_c in (lower, upper].
    Staircase {
        p_c_pa: [f64; 2],
        friction: [Option<f64>; 2],
    },
    /// A wet run gone on drained from a level (`--drain-from`): the P_c of the layer its wet
    /// holds made is at most `p_c_at_most_pa`.
    Continuation {
        on_ramp: bool,
        wet_rate_kpa_min: f64,
        drained_from_pa: f64,
        p_c_at_most_pa: f64,
        friction_at_most: Option<f64>,
    },
}

impl Drained {
    /// The fresh packing's P_c bracket (a ramp's is one point); None for a continuation.
    fn fresh_range_pa(&self) -> Option<[f64; 2]> {
        match *self {
            Drained::Ramp { p_c_pa, .. } => Some([p_c_pa; 2]),
            Drained::Staircase { p_c_pa, .. } => Some(p_c_pa),
            Drained::Continuation { .. } => None,
        }
    }
}

/// One wet run of a group, against the band from the group's reference P_c (the middle of the
/// consistent range, else the least-squares P_c).
#[derive(Debug, Clone, Serialize)]
struct RunLine {
    rate_kpa_min: f64,
    p_fail_ramp_pa: f64,
    band_pa: [f64; 2],
    k_beta_at_reference: Option<f64>,
}

/// One packing at one compression and one diffusivity.
#[derive(Debug, Clone, Serialize)]
struct Group {
    packing_seed: u64,
    time_compression: f64,
    diffusivity_m2_s: f64,
    k_beta_bounds: [f64; 2],
    consistent: bool,
    p_c_range_pa: [f64; 2],
    friction_range: [Option<f64>; 2],
    gap_pa: f64,
    p_c_fit_pa: f64,
    k_beta_fit: Option<f64>,
    rms_residual_pa: f64,
    p_c_reference_pa: f64,
    runs: Vec<RunLine>,
    drained: Vec<Drained>,
}

fn read_rows(path: &Path) -> Result<Vec<Row>, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Input {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let at = format!("{}, line {}", path.display(), i + 1);
            match serde_json::from_str::<Row>(l) {
                Ok(row) => Ok(Row { at, ..row }),
                Err(e) => Err(Error::Input {
                    path: at,
                    message: format!(
                        "not a coupled run's JSON row ({e}); give rows of `faultmargin \
                         simulate --json` or `sweep --json`"
                    ),
                }),
            }
        })
        .collect()
}

/// The row's P_c and lag must be the scene's: a row of another scene (or other --set) would be
/// judged against the wrong σn, τ or L. (μ is τ/(σn − P_c) with the scene's σn and τ: the rows
/// do not carry them.)
fn check_row_against_scene(scene: &Scene, row: &Row) -> Result<(), Error> {
    let mismatch = |what: &str, row_v: f64, scene_v: f64| Error::Input {
        path: row.at.clone(),
        message: format!(
            "the run's {what} is {row_v} but --scene gives {scene_v} (run scene \"{}\"): pass \
             the scene file and the --set overrides the run was made with",
            row.scene
        ),
    };
    let p_c = scene.threshold_pa();
    if (row.p_c_pa - p_c).abs() > 1e-9 * p_c.abs().max(1.0) {
        return Err(mismatch("P_c = σn − τ/μ (Pa)", row.p_c_pa, p_c));
    }
    let l = scene.length_m();
    let lag_1 = eq_pfail_pa(0.0, l, row.rate_pa_s, row.diffusivity_m2_s, 1.0);
    let row_lag_1 = row.eq_pfail_kbeta_1_pa - row.p_c_pa;
    if (row_lag_1 - lag_1).abs() > 1e-6 * lag_1.abs().max(1e-3) {
        return Err(mismatch(
            "eq:pfail lag at Kβ = 1 (Pa; L² Ṗ/(4α))",
            row_lag_1,
            lag_1,
        ));
    }
    Ok(())
}

pub fn run(a: &CalibrateArgs) -> Result<(), Error> {
    let scene = &a.scene.load()?;
    let &[kb_lo, kb_hi] = a.k_beta.as_slice() else {
        return Err(Error::Input {
            path: "--k-beta".into(),
            message: format!(
                "give it once, with two values (LOW HIGH), not {:?}",
                a.k_beta
            ),
        });
    };
    let mut rows = Vec::new();
    for path in &a.runs {
        for r in read_rows(path)? {
            check_row_against_scene(scene, &r)?;
            rows.push(r);
        }
    }
    let (sn, tau) = (scene.normal_stress_pa(), scene.file.fault.shear_stress_pa);
    let friction = |p_c: f64| effective::friction_for(sn, tau, p_c);
    // Wet runs proper, failed and not stopped: the ones eq:pfail predicts. A group is one
    // packing at one compression and one α (runs with another κ have another lag).
    let mut wet: Vec<&Row> = rows.iter().filter(|r| r.is_wet_failure()).collect();
    wet.sort_by(|x, y| {
        (x.packing_seed.cmp(&y.packing_seed))
            .then(x.time_compression.total_cmp(&y.time_compression))
            .then(x.diffusivity_m2_s.total_cmp(&y.diffusivity_m2_s))
            .then(x.rate_pa_s.total_cmp(&y.rate_pa_s))
    });
    let key = |r: &Row| {
        (
            r.packing_seed,
            r.time_compression.to_bits(),
            r.diffusivity_m2_s.to_bits(),
        )
    };
    let mut groups = Vec::new();
    // Every wet failure lands in a group; a drained row is used where it is shown.
    let mut used: Vec<bool> = rows.iter().map(Row::is_wet_failure).collect();
    for mine in wet.chunk_by(|x, y| key(x) == key(y)) {
        let (seed, c, alpha) = (
            mine[0].packing_seed,
            mine[0].time_compression,
            mine[0].diffusivity_m2_s,
        );
        let failures = mine
            .iter()
            .map(|r| RateFailure::new(r.rate_pa_s, r.p_fail_ramp_pa, scene.length_m(), alpha))
            .collect::<Result<Vec<_>, _>>()
            .and_then(|runs| effective::fit(&runs, [kb_lo, kb_hi]).map(|f| (runs, f)));
        let (failures, fit) = failures.map_err(|e| Error::Input {
            path: format!("the wet runs of packing seed {seed} at c = {c}, α = {alpha} m²/s"),
            message: e.to_string(),
        })?;
        let mut drained = Vec::new();
        for (i, r) in rows.iter().enumerate() {
            if !r.failed || r.interrupted || !r.same_packing_and_c(seed, c) {
                continue;
            }
            let d = if r.drained && r.drained_from_pa.is_none() {
                match (r.protocol, r.p_c_drained_range_pa) {
                    (Some(ProtocolKind::Ramp), _) => Some(Drained::Ramp {
                        p_c_pa: r.p_fail_pa,
                        friction: friction(r.p_fail_pa),
                    }),
                    (_, Some([lo, hi])) => Some(Drained::Staircase {
                        p_c_pa: [lo, hi],
                        friction: [friction(lo), friction(hi)],
                    }),
                    _ => None,
                }
            } else if let (Some(from), Some(at_most)) =
                (r.drained_from_pa, r.p_c_drained_at_most_pa)
            {
                Some(Drained::Continuation {
                    on_ramp: r.drain_ramp,
                    wet_rate_kpa_min: r.rate_pa_s * 0.06,
                    drained_from_pa: from,
                    p_c_at_most_pa: at_most,
                    friction_at_most: friction(at_most),
                })
            } else {
                None
            };
            if let Some(d) = d {
                used[i] = true;
                drained.push(d);
            }
        }
        let consistent = fit.consistent();
        let [lo, hi] = fit.p_c_range_pa;
        let p_c_ref = if consistent {
            0.5 * (lo + hi)
        } else {
            fit.p_c_fit_pa
        };
        let l = scene.length_m();
        groups.push(Group {
            packing_seed: seed,
            time_compression: c,
            diffusivity_m2_s: alpha,
            k_beta_bounds: fit.k_beta_bounds,
            consistent,
            p_c_range_pa: fit.p_c_range_pa,
            // μ rises with P_c: the range's ends map to the μ range's ends.
            friction_range: [friction(lo), friction(hi)],
            gap_pa: fit.gap_pa(),
            p_c_fit_pa: fit.p_c_fit_pa,
            k_beta_fit: fit.k_beta_fit,
            rms_residual_pa: fit.rms_residual_pa,
            p_c_reference_pa: p_c_ref,
            runs: failures
                .iter()
                .map(|f| RunLine {
                    rate_kpa_min: f.rate_pa_s * 0.06,
                    p_fail_ramp_pa: f.p_fail_pa,
                    band_pa: [
                        eq_pfail_pa(p_c_ref, l, f.rate_pa_s, alpha, kb_hi),
                        eq_pfail_pa(p_c_ref, l, f.rate_pa_s, alpha, kb_lo),
                    ],
                    k_beta_at_reference: f.k_beta_at(p_c_ref),
                })
                .collect(),
            drained,
        });
    }
    if groups.is_empty() {
        return Err(Error::Input {
            path: a
                .runs
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            message: "no failed wet run among the rows (drained runs and continuations give \
                      P_c, not a rate's P^b_fail)"
                .into(),
        });
    }
    let unused: Vec<&str> = rows
        .iter()
        .zip(&used)
        .filter(|(_, u)| !**u)
        .map(|(r, _)| r.at.as_str())
        .collect();
    if !unused.is_empty() {
        eprintln!(
            "calibrate: {} row(s) not used (not failed, interrupted, or a drained run with no \
             wet runs of its packing and compression): {}",
            unused.len(),
            unused.join("; ")
        );
    }
    if let Some(dir) = &a.svg {
        std::fs::create_dir_all(dir).map_err(|e| Error::Output {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        for g in &groups {
            effective_svg(dir, scene, g)?;
        }
    }
    if a.json {
        for g in &groups {
            output::json_line(g)?;
        }
        return Ok(());
    }
    print_text(scene, &groups);
    Ok(())
}

fn fmt_mu(mu: Option<f64>) -> String {
    mu.map_or("–".into(), |m| format!("{m:.4}"))
}

fn print_text(scene: &Scene, groups: &[Group]) {
    println!(
        "effective eq:pfail of scene \"{}\": σn {:.2} kPa, τ {:.2} kPa, L {:.3} m; the scene's \
         μ = {:.3} gives P_c = {:.2} kPa",
        scene.file.name,
        scene.normal_stress_pa() / 1e3,
        scene.file.fault.shear_stress_pa / 1e3,
        scene.length_m(),
        scene.file.fault.friction,
        scene.threshold_pa() / 1e3
    );
    for g in groups {
        let [kb_lo, kb_hi] = g.k_beta_bounds;
        println!(
            "\npacking seed {}, c = {}, α = {:.4} m²/s: {} wet run(s) at {} kPa/min",
            g.packing_seed,
            g.time_compression,
            g.diffusivity_m2_s,
            g.runs.len(),
            g.runs
                .iter()
                .map(|r| format!("{:.0}", r.rate_kpa_min))
                .collect::<Vec<_>>()
                .join(", ")
        );
        let [lo, hi] = g.p_c_range_pa;
        if g.consistent {
            println!(
                "  one P_c puts every run inside eq:pfail's band (Kβ {kb_hi} … {kb_lo}): P_c in \
                 [{:.2}, {:.2}] kPa, μ in [{}, {}]",
                lo / 1e3,
                hi / 1e3,
                fmt_mu(g.friction_range[0]),
                fmt_mu(g.friction_range[1])
            );
        } else {
            println!(
                "  NO P_c puts every run inside eq:pfail's band (Kβ {kb_hi} … {kb_lo}): the \
                 runs need P_c ≥ {:.2} and ≤ {:.2} kPa, {:.2} kPa apart",
                lo / 1e3,
                hi / 1e3,
                g.gap_pa / 1e3
            );
        }
        println!(
            "  least squares P = P_c + (1 + 1/Kβ) L²Ṗ/(8α): P_c {:.2} kPa, Kβ {}, rms residual \
             {:.2} kPa",
            g.p_c_fit_pa / 1e3,
            g.k_beta_fit
                .map_or("– (no rise the lag can carry)".into(), |k| format!(
                    "{k:.3}"
                )),
            g.rms_residual_pa / 1e3
        );
        for d in &g.drained {
            let (what, measured) = match d {
                Drained::Ramp { p_c_pa, friction } => (
                    "drained ramp, fresh packing".to_string(),
                    format!("P_c {:.2} kPa (μ {})", p_c_pa / 1e3, fmt_mu(*friction)),
                ),
                Drained::Staircase { p_c_pa, friction } => (
                    "drained staircase, fresh packing".to_string(),
                    format!(
                        "P_c in ({:.2}, {:.2}] kPa (μ in ({}, {}])",
                        p_c_pa[0] / 1e3,
                        p_c_pa[1] / 1e3,
                        fmt_mu(friction[0]),
                        fmt_mu(friction[1])
                    ),
                ),
                Drained::Continuation {
                    on_ramp,
                    wet_rate_kpa_min,
                    drained_from_pa,
                    p_c_at_most_pa,
                    friction_at_most,
                } => (
                    format!(
                        "the {wet_rate_kpa_min:.0} kPa/min run wet below {:.2} kPa, then drained {}",
                        drained_from_pa / 1e3,
                        if *on_ramp {
                            "on the ramp"
                        } else {
                            "by a sudden ΔP"
                        }
                    ),
                    format!(
                        "P_c of the wet-injected layer ≤ {:.2} kPa (μ ≤ {})",
                        p_c_at_most_pa / 1e3,
                        fmt_mu(*friction_at_most)
                    ),
                ),
            };
            let against = match d.fresh_range_pa() {
                Some([d_lo, d_hi]) if g.consistent => format!(
                    "; the effective P_c is {:+.2} … {:+.2} kPa from it",
                    (lo - d_hi) / 1e3,
                    (hi - d_lo) / 1e3
                ),
                _ => String::new(),
            };
            println!("  {what} (measured): {measured}{against}");
        }
        let mut table = Table::new(&[
            ("rate (kPa/min)", Align::Right),
            ("ramp-eq (kPa)", Align::Right),
            (
                if g.consistent {
                    "band from the mid P_c (kPa)"
                } else {
                    "band from the fitted P_c (kPa)"
                },
                Align::Right,
            ),
            ("Kβ there (–)", Align::Right),
        ])
        .indent(2);
        for r in &g.runs {
            table.row(vec![
                format!("{:.0}", r.rate_kpa_min),
                format!("{:.2}", r.p_fail_ramp_pa / 1e3),
                format!("{:.2} – {:.2}", r.band_pa[0] / 1e3, r.band_pa[1] / 1e3),
                r.k_beta_at_reference
                    .map_or("– (at or below P_c + g)".into(), |k| format!("{k:.3}")),
            ]);
        }
        table.print();
    }
}

fn effective_svg(dir: &Path, scene: &Scene, g: &Group) -> Result<(), Error> {
    let l = scene.length_m();
    let alpha = g.diffusivity_m2_s;
    let p_c = g.p_c_reference_pa;
    let [kb_lo, kb_hi] = g.k_beta_bounds;
    let top_kpa_min = g.runs.iter().map(|r| r.rate_kpa_min).fold(0.0, f64::max) * 1.1;
    let rates: Vec<f64> = (0..=60)
        .map(|k| top_kpa_min * k as f64 / 60.0 / 0.06)
        .collect();
    let line = |kb: f64| {
        eq_pfail_curve(
            format!(
                "eq:pfail Kβ = {kb}, effective P_c {:.2} kPa{}",
                p_c / 1e3,
                if g.consistent {
                    ""
                } else {
                    " (fit; no P_c fits)"
                }
            ),
            &rates,
            [p_c, l, alpha, kb],
        )
    };
    let mut curves = vec![line(kb_lo), line(kb_hi)];
    curves.push(Curve {
        label: "coupled surrogate, ramp-eq P^b_fail".into(),
        points: vec![],
        markers: g
            .runs
            .iter()
            .map(|r| (r.rate_kpa_min, r.p_fail_ramp_pa / 1e3))
            .collect(),
        markers_only: true,
    });
    let hlines = g
        .drained
        .iter()
        .map(|d| match d {
            Drained::Ramp { p_c_pa, .. } => HLine {
                label: format!("drained ramp P_c {:.2} kPa (measured)", p_c_pa / 1e3),
                y: p_c_pa / 1e3,
            },
            Drained::Staircase { p_c_pa, .. } => HLine {
                label: format!(
                    "drained staircase P_c ≤ {:.2} kPa (measured)",
                    p_c_pa[1] / 1e3
                ),
                y: p_c_pa[1] / 1e3,
            },
            Drained::Continuation {
                wet_rate_kpa_min,
                p_c_at_most_pa,
                ..
            } => HLine {
                label: format!(
                    "drained after {wet_rate_kpa_min:.0} kPa/min wet: P_c ≤ {:.2} kPa",
                    p_c_at_most_pa / 1e3
                ),
                y: p_c_at_most_pa / 1e3,
            },
        })
        .collect();
    write_svg(
        &dir.join(format!(
            "fig_effective_seed{}_c{}_alpha{:.3}.svg",
            g.packing_seed, g.time_compression, g.diffusivity_m2_s
        )),
        &Chart {
            title: format!(
                "effective eq:pfail, packing seed {}, c = {}, α = {:.3} m²/s",
                g.packing_seed, g.time_compression, g.diffusivity_m2_s
            ),
            x_label: "rate (kPa/min)".into(),
            y_label: "P^b_fail (kPa)".into(),
            curves,
            hlines,
        },
    )
}
