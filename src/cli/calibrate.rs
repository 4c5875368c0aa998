//! `faultmargin calibrate`: the effective P_c (μ) and Kβ of `eq:pfail` from coupled runs already
//! made (`simulate --json` / `sweep --json` rows), per packing and compression, beside the
//! packing's drained P_c where a drained run is among the rows. The model is
//! [`faultmargin::coupled::effective`]; this file reads rows, groups them and prints.

use super::coupled::eq_pfail_curve;
use faultmargin::Error;
use faultmargin::coupled::effective::{self, EffectiveFit, RateFailure};
use faultmargin::coupled::eq_pfail_pa;
use faultmargin::plot::{Chart, Curve, HLine, write_svg};
use faultmargin::scene::{ProtocolKind, Scene};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `faultmargin calibrate`'s options (the scene comes separately).
#[derive(clap::Args, Clone)]
pub struct CalibrateArgs {
    /// JSON-lines files of coupled runs (`simulate --json`, `sweep --json`), e.g.
    /// docs/coupled_L72_c1_seed2.jsonl. Wet runs are grouped by packing seed and compression
    /// c; drained runs (`--drained`, a drained ramp above all) of the same packing and c are
    /// shown beside the group as its measured P_c.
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
    p_c_drained_range_pa: Option<[f64; 2]>,
}

/// A drained measurement of the group's packing.
#[derive(Debug, Clone, Serialize)]
struct Drained {
    /// "ramp" (P^b at failure is P_c) or "staircase" (P_c in the bracket).
    protocol: &'static str,
    p_c_pa: [f64; 2],
    friction: [Option<f64>; 2],
}

/// One packing at one compression.
#[derive(Debug, Clone, Serialize)]
struct Group {
    packing_seed: u64,
    time_compression: f64,
    rates_kpa_min: Vec<f64>,
    p_fail_ramp_pa: Vec<f64>,
    k_beta_bounds: [f64; 2],
    consistent: bool,
    p_c_range_pa: [f64; 2],
    friction_range: [Option<f64>; 2],
    gap_pa: f64,
    p_c_fit_pa: f64,
    k_beta_fit: Option<f64>,
    rms_residual_pa: f64,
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
            serde_json::from_str::<Row>(l).map_err(|e| Error::Input {
                path: format!("{}, line {}", path.display(), i + 1),
                message: format!(
                    "not a coupled run's JSON row ({e}); give rows of `faultmargin simulate \
                     --json` or `sweep --json`"
                ),
            })
        })
        .collect()
}

/// The row's lag must be the scene's: a row of another scene (or other --set) would be judged
/// against the wrong σn, τ or L.
fn check_row_against_scene(scene: &Scene, row: &Row, at: &str) -> Result<(), Error> {
    let mismatch = |what: &str, row_v: f64, scene_v: f64| Error::Input {
        path: at.to_string(),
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

pub fn calibrate(scene: &Scene, a: &CalibrateArgs) -> Result<(), Error> {
    let bounds = [a.k_beta[0], a.k_beta[1]];
    let mut rows = Vec::new();
    for path in &a.runs {
        for (i, r) in read_rows(path)?.into_iter().enumerate() {
            check_row_against_scene(scene, &r, &format!("{}, row {}", path.display(), i + 1))?;
            rows.push(r);
        }
    }
    let (sn, tau) = (scene.normal_stress_pa(), scene.file.fault.shear_stress_pa);
    let friction = |p_c: f64| effective::friction_for(sn, tau, p_c);
    // Wet runs proper, failed and not stopped: the ones eq:pfail predicts.
    let wet: Vec<&Row> = rows
        .iter()
        .filter(|r| !r.drained && r.drained_from_pa.is_none() && r.failed && !r.interrupted)
        .collect();
    let mut keys: Vec<(u64, f64)> = wet
        .iter()
        .map(|r| (r.packing_seed, r.time_compression))
        .collect();
    keys.sort_by(|x, y| x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)));
    keys.dedup();
    if keys.is_empty() {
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
    let mut wet = wet;
    wet.sort_by(|x, y| x.rate_pa_s.total_cmp(&y.rate_pa_s));
    let mut groups = Vec::new();
    for (seed, c) in keys {
        let mut mine: Vec<&Row> = wet
            .iter()
            .copied()
            .filter(|r| r.packing_seed == seed && r.time_compression == c)
            .collect();
        mine.sort_by(|x, y| x.rate_pa_s.total_cmp(&y.rate_pa_s));
        let fit = mine
            .iter()
            .map(|r| {
                RateFailure::new(
                    r.rate_pa_s,
                    r.p_fail_ramp_pa,
                    scene.length_m(),
                    r.diffusivity_m2_s,
                )
            })
            .collect::<Result<Vec<_>, _>>()
            .and_then(|runs| effective::fit(&runs, bounds))
            .map_err(|e| Error::Input {
                path: format!("the wet runs of packing seed {seed} at c = {c}"),
                message: e.to_string(),
            })?;
        let drained = rows
            .iter()
            .filter(|r| {
                r.drained
                    && r.failed
                    && r.drained_from_pa.is_none()
                    && r.packing_seed == seed
                    && r.time_compression == c
            })
            .filter_map(|r| match (r.protocol, r.p_c_drained_range_pa) {
                (Some(ProtocolKind::Ramp), _) => Some(Drained {
                    protocol: "ramp",
                    p_c_pa: [r.p_fail_pa; 2],
                    friction: [friction(r.p_fail_pa); 2],
                }),
                (_, Some([lo, hi])) => Some(Drained {
                    protocol: "staircase",
                    p_c_pa: [lo, hi],
                    friction: [friction(lo), friction(hi)],
                }),
                _ => None,
            })
            .collect();
        groups.push(group(seed, c, &mine, &fit, drained, &friction));
    }
    if let Some(dir) = &a.svg {
        std::fs::create_dir_all(dir).map_err(|e| Error::Output {
            path: dir.display().to_string(),
            message: e.to_string(),
        })?;
        for g in &groups {
            effective_svg(dir, scene, &wet, g)?;
        }
    }
    if a.json {
        for g in &groups {
            println!(
                "{}",
                serde_json::to_string(g).expect("plain data serialises")
            );
        }
        return Ok(());
    }
    print_text(scene, &wet, &groups);
    Ok(())
}

fn group(
    seed: u64,
    c: f64,
    mine: &[&Row],
    fit: &EffectiveFit,
    drained: Vec<Drained>,
    friction: &dyn Fn(f64) -> Option<f64>,
) -> Group {
    Group {
        packing_seed: seed,
        time_compression: c,
        rates_kpa_min: mine.iter().map(|r| r.rate_pa_s * 0.06).collect(),
        p_fail_ramp_pa: mine.iter().map(|r| r.p_fail_ramp_pa).collect(),
        k_beta_bounds: fit.k_beta_bounds,
        consistent: fit.consistent(),
        p_c_range_pa: fit.p_c_range_pa,
        // μ rises with P_c: the range's ends map to the μ range's ends.
        friction_range: [friction(fit.p_c_range_pa[0]), friction(fit.p_c_range_pa[1])],
        gap_pa: fit.gap_pa(),
        p_c_fit_pa: fit.p_c_fit_pa,
        k_beta_fit: fit.k_beta_fit,
        rms_residual_pa: fit.rms_residual_pa,
        drained,
    }
}

fn fmt_mu(mu: Option<f64>) -> String {
    mu.map_or("–".into(), |m| format!("{m:.4}"))
}

fn print_text(scene: &Scene, wet: &[&Row], groups: &[Group]) {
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
            "\npacking seed {}, c = {}: {} wet run(s) at {} kPa/min",
            g.packing_seed,
            g.time_compression,
            g.rates_kpa_min.len(),
            g.rates_kpa_min
                .iter()
                .map(|r| format!("{r:.0}"))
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
            let [d_lo, d_hi] = d.p_c_pa;
            let measured = if d.protocol == "ramp" {
                format!("P_c {:.2} kPa (μ {})", d_hi / 1e3, fmt_mu(d.friction[1]))
            } else {
                format!(
                    "P_c in ({:.2}, {:.2}] kPa (μ in ({}, {}])",
                    d_lo / 1e3,
                    d_hi / 1e3,
                    fmt_mu(d.friction[0]),
                    fmt_mu(d.friction[1])
                )
            };
            let against = if g.consistent {
                format!(
                    "the effective P_c is {:+.2} … {:+.2} kPa from it",
                    (lo - d_hi) / 1e3,
                    (hi - d_lo) / 1e3
                )
            } else {
                String::new()
            };
            println!("  drained {} (measured): {measured}; {against}", d.protocol);
        }
        let p_c_mid = 0.5 * (lo + hi);
        println!(
            "  {:>12}  {:>11}  {:>32}  {:>22}",
            "rate kPa/min",
            "ramp-eq kPa",
            if g.consistent {
                "band from the mid P_c, kPa"
            } else {
                "band from the fitted P_c, kPa"
            },
            "Kβ there (–)"
        );
        let p_c_ref = if g.consistent { p_c_mid } else { g.p_c_fit_pa };
        for r in wet.iter().filter(|r| {
            r.packing_seed == g.packing_seed && r.time_compression == g.time_compression
        }) {
            let band_lo = eq_pfail_pa(
                p_c_ref,
                scene.length_m(),
                r.rate_pa_s,
                r.diffusivity_m2_s,
                kb_hi,
            );
            let band_hi = eq_pfail_pa(
                p_c_ref,
                scene.length_m(),
                r.rate_pa_s,
                r.diffusivity_m2_s,
                kb_lo,
            );
            let k_there = RateFailure::new(
                r.rate_pa_s,
                r.p_fail_ramp_pa,
                scene.length_m(),
                r.diffusivity_m2_s,
            )
            .ok()
            .and_then(|f| f.k_beta_at(p_c_ref));
            println!(
                "  {:>12.0}  {:>11.2}  {:>15.2} – {:<14.2}  {:>22}",
                r.rate_pa_s * 0.06,
                r.p_fail_ramp_pa / 1e3,
                band_lo / 1e3,
                band_hi / 1e3,
                k_there.map_or("– (at or below P_c + g)".into(), |k| format!("{k:.3}"))
            );
        }
    }
}

fn effective_svg(dir: &Path, scene: &Scene, wet: &[&Row], g: &Group) -> Result<(), Error> {
    let l = scene.length_m();
    let mine: Vec<&&Row> = wet
        .iter()
        .filter(|r| r.packing_seed == g.packing_seed && r.time_compression == g.time_compression)
        .collect();
    let Some(first) = mine.first() else {
        return Ok(());
    };
    let alpha = first.diffusivity_m2_s;
    let p_c = if g.consistent {
        0.5 * (g.p_c_range_pa[0] + g.p_c_range_pa[1])
    } else {
        g.p_c_fit_pa
    };
    let [kb_lo, kb_hi] = g.k_beta_bounds;
    let top_kpa_min = g.rates_kpa_min.iter().copied().fold(0.0, f64::max) * 1.1;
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
        markers: mine
            .iter()
            .map(|r| (r.rate_pa_s * 0.06, r.p_fail_ramp_pa / 1e3))
            .collect(),
        markers_only: true,
    });
    let hlines = g
        .drained
        .iter()
        .map(|d| HLine {
            label: if d.protocol == "ramp" {
                format!("drained ramp P_c {:.2} kPa (measured)", d.p_c_pa[1] / 1e3)
            } else {
                format!(
                    "drained staircase P_c ≤ {:.2} kPa (measured)",
                    d.p_c_pa[1] / 1e3
                )
            },
            y: d.p_c_pa[1] / 1e3,
        })
        .collect();
    write_svg(
        &dir.join(format!(
            "fig_effective_seed{}_c{}.svg",
            g.packing_seed, g.time_compression
        )),
        &Chart {
            title: format!(
                "effective eq:pfail, packing seed {}, c = {}",
                g.packing_seed, g.time_compression
            ),
            x_label: "rate (kPa/min)".into(),
            y_label: "P^b_fail (kPa)".into(),
            curves,
            hlines,
        },
    )
}
