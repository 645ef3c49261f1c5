//! `vknerf-bench frontier`: speed against accuracy against size. For one
//! scene, trains a sweep of hash-table sizes (and, at the automatic size,
//! other level counts and network widths) and presets, each within the same
//! training-time budget ([`super::quality::run_configs`]: the clock stops
//! while held-out views are scored), and draws held-out PSNR against training
//! time, against parameters and against render milliseconds per view,
//! marking `--size auto`'s choice ([`crate::config::sizing`]) and the Pareto
//! front (fewest parameters, or fastest render, for the PSNR). Peer figures
//! (published or measured elsewhere: a JSON list of name, seconds, PSNR and
//! parameters) are drawn on the same axes. [`AutoCheck`] says whether the
//! automatic size is within [`AUTO_TOLERANCE_DB`] of the best fixed size
//! with at most [`AUTO_PARAMETER_SHARE`] of its parameters, or why not.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::charts::{self, Line, Mark, Scatter};
use super::quality::{self, QualityOptions, QualityRun};
use crate::config::sizing::{MemoryLimits, SceneStats, SizeRequest, TableSize};
use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::nerf::config::ModelConfig;
use crate::oracle::hash_encode::HashGridConfig;
use crate::vk::Context;

/// The automatic size's target: within this many dB of the best fixed size.
pub const AUTO_TOLERANCE_DB: f64 = 0.5;

/// ... with at most this share of its parameters.
pub const AUTO_PARAMETER_SHARE: f64 = 0.25;

/// What the sweep trains.
#[derive(Debug, Clone)]
pub struct FrontierOptions {
    /// Presets; each hash-grid preset gets the size sweep, a dense one is
    /// trained at its own size.
    pub presets: Vec<String>,
    /// log2 table sizes of the sweep.
    pub sizes: Vec<u32>,
    /// Level counts tried at the automatic table size.
    pub levels: Vec<u32>,
    /// Network widths (both MLPs' neurons: 16, 32, 64, 128) tried at the
    /// automatic table size.
    pub widths: Vec<u32>,
    /// The budget, evaluation points, held-out views, repeats and batch
    /// (its `presets` and `sizes` are unused).
    pub quality: QualityOptions,
}

/// Which part of the sweep a configuration is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointKind {
    /// `--size auto`'s choice.
    Auto,
    /// A fixed table size.
    Fixed,
    /// The automatic size with another level count.
    Levels,
    /// The automatic size with another network width.
    Width,
    /// A dense preset at its own size.
    Dense,
}

/// One configuration of the sweep, as trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrontierPoint {
    /// Its label (as the run's).
    pub label: String,
    /// Its preset.
    pub preset: String,
    /// Which part of the sweep.
    pub kind: PointKind,
    /// log2 table entries (hash-grid models).
    pub log2_table: Option<u32>,
    /// Levels (hash-grid models).
    pub levels: Option<u32>,
    /// Both networks' width (hash-grid models).
    pub width: Option<u32>,
    /// Trainable parameters.
    pub parameters: u64,
    /// Training seconds at the last point.
    pub seconds: f64,
    /// Held-out PSNR at the last point (median over repeats).
    pub psnr: f64,
    /// Render and score ms per held-out view at the last point.
    pub render_ms: f64,
    /// On the front of PSNR against parameters.
    pub front_parameters: bool,
    /// On the front of PSNR against render ms.
    pub front_render: bool,
}

/// A peer's figure drawn beside the sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Peer {
    /// What it is (e.g. "nerfstudio instant-ngp, CPU").
    pub name: String,
    /// Training seconds.
    pub seconds: f64,
    /// Held-out PSNR, dB.
    pub psnr: f64,
    /// Trainable parameters, where known (drawn on the parameters chart).
    #[serde(default)]
    pub parameters: Option<u64>,
    /// Render ms per view, where known (drawn on the render chart).
    #[serde(default)]
    pub render_ms: Option<f64>,
    /// Where the figure comes from.
    #[serde(default)]
    pub source: Option<String>,
}

/// Reads a peers file: a JSON list of [`Peer`]s. Errors name the file, the
/// entry and the field.
pub fn read_peers(path: &Path) -> Result<Vec<Peer>> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| Error::Invalid(format!("{}: not JSON: {e}", path.display())))?;
    let list = value.as_array().ok_or_else(|| {
        Error::Invalid(format!(
            "{}: expected a list of {{\"name\", \"seconds\", \"psnr\", \"parameters\"}} objects",
            path.display()
        ))
    })?;
    let mut peers = Vec::new();
    for (i, v) in list.iter().enumerate() {
        let peer: Peer = serde_json::from_value(v.clone())
            .map_err(|e| Error::Invalid(format!("{}: entry {i}: {e}", path.display())))?;
        let bad = |field: &str, what: String| {
            Error::Invalid(format!(
                "{}: entry {i} ('{}'): {field} {what}",
                path.display(),
                peer.name
            ))
        };
        if !(peer.seconds.is_finite() && peer.seconds > 0.0) {
            return Err(bad(
                "seconds",
                format!("is {}; give a positive time", peer.seconds),
            ));
        }
        if !peer.psnr.is_finite() {
            return Err(bad("psnr", format!("is {}", peer.psnr)));
        }
        if peer.parameters == Some(0) {
            return Err(bad("parameters", "is 0".into()));
        }
        if let Some(r) = peer.render_ms.filter(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(bad("render_ms", format!("is {r}")));
        }
        peers.push(peer);
    }
    Ok(peers)
}

/// The sweep's configurations for `train` on a device of `limits`: per
/// hash-grid preset the automatic size, each fixed size (but the automatic
/// one's, which its run stands for), and the automatic size with each other
/// level count and width; per dense preset its own. `budget_samples`: per
/// preset, the samples its automatic size's run trains in the budget (the
/// sizing rule's budget term; `None`: the images' table alone).
pub fn configurations(
    opts: &FrontierOptions,
    train: &Dataset,
    limits: &MemoryLimits,
    budget_samples: &dyn Fn(&str) -> Option<u64>,
) -> Result<Vec<(String, ModelConfig, PointKind)>> {
    let stats = SceneStats::of(train);
    let mut out = Vec::new();
    for preset in &opts.presets {
        let mut base = ModelConfig::preset_for(preset, train)?;
        if let Some(b) = opts.quality.batch_samples {
            base.batch_samples = b;
        }
        if base.dense.is_some() {
            out.push((preset.clone(), base, PointKind::Dense));
            continue;
        }
        let auto_request = SizeRequest {
            table: Some(TableSize::Auto),
            max_params: None,
            budget_samples: budget_samples(preset),
        };
        let (auto, _) = base.clone().sized(&auto_request, &stats, limits)?;
        let t_auto = auto.encoding.log2_hashmap_size;
        out.push((
            format!("{preset} auto (2^{t_auto})"),
            auto.clone(),
            PointKind::Auto,
        ));
        for &t in opts.sizes.iter().filter(|&&t| t != t_auto) {
            let request = SizeRequest {
                table: Some(TableSize::Log2(t)),
                max_params: None,
                ..Default::default()
            };
            let (cfg, _) = base
                .clone()
                .sized(&request, &stats, limits)
                .map_err(|e| Error::Invalid(format!("--sizes {t}: {e}")))?;
            out.push((format!("{preset} 2^{t}"), cfg, PointKind::Fixed));
        }
        let e = auto.encoding;
        let n_max = e.max_resolution().round() as u32;
        for &l in opts.levels.iter().filter(|&&l| l != e.n_levels) {
            let mut cfg = auto.clone();
            cfg.encoding = HashGridConfig {
                footprint_weighting: e.footprint_weighting,
                ..HashGridConfig::from_max_resolution(
                    l,
                    e.n_features_per_level,
                    t_auto,
                    e.base_resolution,
                    n_max,
                )
            };
            cfg.network.n_input = cfg.encoding.n_output_dims() as u32;
            cfg.validate()
                .map_err(|err| Error::Invalid(format!("--levels {l}: {err}")))?;
            out.push((format!("{preset} 2^{t_auto} L={l}"), cfg, PointKind::Levels));
        }
        for &w in opts.widths.iter().filter(|&&w| w != auto.network.n_neurons) {
            let mut cfg = auto.clone();
            cfg.network.n_neurons = w;
            cfg.rgb_network.n_neurons = w;
            cfg.validate()
                .map_err(|err| Error::Invalid(format!("--widths {w}: {err}")))?;
            out.push((format!("{preset} 2^{t_auto} w={w}"), cfg, PointKind::Width));
        }
    }
    Ok(out)
}

/// For points `(x, y)` (lower x and higher y better), which are on the
/// Pareto front: no other point has at most its x and more y, or less x and
/// as much y.
pub fn pareto(points: &[(f64, f64)]) -> Vec<bool> {
    points
        .iter()
        .map(|&(x, y)| {
            !points
                .iter()
                .any(|&(u, v)| (u <= x && v > y) || (u < x && v >= y))
        })
        .collect()
}

/// Whether the automatic size meets its target against the fixed sizes of
/// its preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutoCheck {
    /// The preset.
    pub preset: String,
    /// The automatic size's label, PSNR and parameters.
    pub auto: (String, f64, u64),
    /// The best fixed size's (the automatic one's run included, which
    /// stands for its own size).
    pub best: (String, f64, u64),
    /// Automatic minus best, dB.
    pub delta_db: f64,
    /// Automatic's parameters over the best's.
    pub parameter_share: f64,
    /// Within [`AUTO_TOLERANCE_DB`] with at most [`AUTO_PARAMETER_SHARE`].
    pub meets: bool,
    /// One sentence: what was found, and where it falls short, why.
    pub verdict: String,
}

/// The sweep's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Frontier {
    /// The runs (curves and stages), in training order.
    pub runs: Vec<QualityRun>,
    /// A point per run.
    pub points: Vec<FrontierPoint>,
    /// The peers drawn beside them.
    pub peers: Vec<Peer>,
    /// Per hash-grid preset, the automatic size against the fixed ones.
    pub auto_checks: Vec<AutoCheck>,
}

impl Frontier {
    /// The points, fronts and checks of `runs` (each of `configs`'s kind
    /// and configuration, in the same order).
    pub fn of(
        runs: Vec<QualityRun>,
        configs: &[(String, ModelConfig, PointKind)],
        peers: Vec<Peer>,
    ) -> Self {
        let points: Vec<FrontierPoint> = runs
            .iter()
            .zip(configs)
            .map(|(r, (_, cfg, kind))| {
                let last = r.points.last();
                let dense = cfg.dense.is_some();
                FrontierPoint {
                    label: r.label.clone(),
                    preset: r.preset.clone(),
                    kind: *kind,
                    log2_table: (!dense).then_some(cfg.encoding.log2_hashmap_size),
                    levels: (!dense).then_some(cfg.encoding.n_levels),
                    width: (!dense).then_some(cfg.network.n_neurons),
                    parameters: r.parameters,
                    seconds: last.map_or(0.0, |p| p.seconds.median),
                    psnr: last.map_or(f64::NAN, |p| p.psnr.median),
                    render_ms: r.render_ms.map_or(f64::NAN, |s| s.median),
                    front_parameters: false,
                    front_render: false,
                }
            })
            .collect();
        Self::from_points(runs, points, peers)
    }

    /// The fronts and checks of `points` (one per run, their flags
    /// recomputed), with `peers` beside them: a redraw with other peers.
    pub fn from_points(
        runs: Vec<QualityRun>,
        mut points: Vec<FrontierPoint>,
        peers: Vec<Peer>,
    ) -> Self {
        let by_params: Vec<(f64, f64)> = points
            .iter()
            .map(|p| (p.parameters as f64, p.psnr))
            .collect();
        let by_render: Vec<(f64, f64)> = points.iter().map(|p| (p.render_ms, p.psnr)).collect();
        for (p, (a, b)) in points
            .iter_mut()
            .zip(pareto(&by_params).into_iter().zip(pareto(&by_render)))
        {
            p.front_parameters = a;
            p.front_render = b;
        }
        let mut auto_checks = Vec::new();
        for auto in points.iter().filter(|p| p.kind == PointKind::Auto) {
            let fixed = points.iter().filter(|p| {
                p.preset == auto.preset && matches!(p.kind, PointKind::Fixed | PointKind::Auto)
            });
            let Some(best) = fixed.clone().max_by(|a, b| a.psnr.total_cmp(&b.psnr)) else {
                continue;
            };
            let delta_db = auto.psnr - best.psnr;
            let share = auto.parameters as f64 / best.parameters.max(1) as f64;
            let meets = delta_db >= -AUTO_TOLERANCE_DB && share <= AUTO_PARAMETER_SHARE;
            // The smallest fixed size within the tolerance of the best: what
            // the target asks the rule to find.
            let smallest_good = fixed
                .clone()
                .filter(|p| p.psnr >= best.psnr - AUTO_TOLERANCE_DB)
                .min_by_key(|p| p.parameters);
            let verdict = if meets {
                format!(
                    "auto ({}) is {delta_db:+.2} dB from the best fixed size ({}) with {:.0} % of \
                     its parameters: the target is met",
                    auto.label,
                    best.label,
                    100.0 * share
                )
            } else {
                let why = match smallest_good {
                    Some(s)
                        if s.parameters as f64 <= AUTO_PARAMETER_SHARE * best.parameters as f64 =>
                    {
                        format!(
                            "{} is within {AUTO_TOLERANCE_DB} dB with {:.0} % of the parameters, \
                             so the rule could have chosen smaller",
                            s.label,
                            100.0 * s.parameters as f64 / best.parameters.max(1) as f64
                        )
                    }
                    _ => {
                        let mut why = format!(
                            "no size in the sweep within {AUTO_TOLERANCE_DB} dB of the best has \
                             at most {:.0} % of its parameters, so the target cannot be met on \
                             this scene in this budget",
                            100.0 * AUTO_PARAMETER_SHARE
                        );
                        if let Some(s) = smallest_good.filter(|_| delta_db < -AUTO_TOLERANCE_DB) {
                            why += &format!(
                                "; auto itself is more than {AUTO_TOLERANCE_DB} dB below it, \
                                 and the smallest size within {AUTO_TOLERANCE_DB} dB of it is {} \
                                 ({:.0} % of the best's parameters)",
                                s.label,
                                100.0 * s.parameters as f64 / best.parameters.max(1) as f64
                            );
                        }
                        why
                    }
                };
                if best.label == auto.label {
                    format!("auto ({}) scored best in the sweep: {why}", auto.label)
                } else {
                    format!(
                        "auto ({}) is {delta_db:+.2} dB from the best fixed size ({}) with {:.0} \
                         % of its parameters: {why}",
                        auto.label,
                        best.label,
                        100.0 * share
                    )
                }
            };
            auto_checks.push(AutoCheck {
                preset: auto.preset.clone(),
                auto: (auto.label.clone(), auto.psnr, auto.parameters),
                best: (best.label.clone(), best.psnr, best.parameters),
                delta_db,
                parameter_share: share,
                meets,
                verdict,
            });
        }
        Frontier {
            runs,
            points,
            peers,
            auto_checks,
        }
    }

    /// This sweep with `other`'s runs added: a run whose label is already
    /// here replaces it in place (a point rerun on a quieter machine), the
    /// others follow; the fronts and checks are recomputed, the peers kept.
    /// An automatic point of a preset that already has one under another
    /// label (the rule changed, and chose another size) supersedes it: the
    /// older run stays as the fixed size it trained (`preset 2^N`, or
    /// `preset 2^N (earlier auto)` where that label is taken).
    pub fn merge(self, other: Frontier) -> Frontier {
        let (mut runs, mut points) = (self.runs, self.points);
        for new in other.points.iter().filter(|p| p.kind == PointKind::Auto) {
            let old: Vec<usize> = (0..points.len())
                .filter(|&i| {
                    let p = &points[i];
                    p.kind == PointKind::Auto && p.preset == new.preset && p.label != new.label
                })
                .collect();
            for i in old {
                let t = points[i].log2_table.unwrap_or(0);
                let mut label = format!("{} 2^{t}", points[i].preset);
                if points.iter().any(|p| p.label == label) {
                    label += " (earlier auto)";
                }
                points[i].kind = PointKind::Fixed;
                points[i].label = label.clone();
                runs[i].label = label;
            }
        }
        for (run, point) in other.runs.into_iter().zip(other.points) {
            match points.iter().position(|p| p.label == point.label) {
                Some(i) => {
                    runs[i] = run;
                    points[i] = point;
                }
                None => {
                    runs.push(run);
                    points.push(point);
                }
            }
        }
        Frontier::from_points(runs, points, self.peers)
    }

    /// A markdown table of the points (and the peers), then the checks.
    pub fn markdown(&self, command: &str) -> String {
        let mut s = format!("```sh\n{command}\n```\n\n");
        s += "| configuration | parameters | table | levels | width | seconds | PSNR (dB) | render ms / view | front (params, render) |\n";
        s += "|---|---:|---:|---:|---:|---:|---:|---:|---|\n";
        let opt = |v: Option<u32>, f: &dyn Fn(u32) -> String| v.map_or("-".into(), f);
        for p in &self.points {
            s += &format!(
                "| {}{} | {} | {} | {} | {} | {:.0} | {:.2} | {:.0} | {}{} |\n",
                p.label,
                if p.kind == PointKind::Auto {
                    " **(auto)**"
                } else {
                    ""
                },
                p.parameters,
                opt(p.log2_table, &|t| format!("2^{t}")),
                opt(p.levels, &|l| l.to_string()),
                opt(p.width, &|w| w.to_string()),
                p.seconds,
                p.psnr,
                p.render_ms,
                if p.front_parameters { "params " } else { "" },
                if p.front_render { "render" } else { "" },
            );
        }
        for p in &self.peers {
            s += &format!(
                "| peer: {} | {} | - | - | - | {:.0} | {:.2} | {} | {} |\n",
                p.name,
                p.parameters.map_or("?".into(), |n| n.to_string()),
                p.seconds,
                p.psnr,
                p.render_ms.map_or("?".into(), |r| format!("{r:.0}")),
                p.source.as_deref().unwrap_or(""),
            );
        }
        for c in &self.auto_checks {
            s += &format!("\n{}: {}\n", c.preset, c.verdict);
        }
        s
    }

    /// Writes `stem_psnr_time`, `stem_psnr_params` and `stem_psnr_render`
    /// (PNG and SVG each).
    pub fn write_charts(&self, stem: &Path, title: &str) -> Result<Vec<PathBuf>> {
        let name = |suffix: &str| charts::suffixed(stem, suffix);
        let mut lines: Vec<Line> = self.runs.iter().map(QualityRun::curve).collect();
        lines.extend(self.peers.iter().map(|p| Line {
            label: format!("peer: {}", p.name),
            points: vec![(p.seconds, p.psnr)],
        }));
        let (a, b) = charts::psnr_chart(
            &name("psnr_time"),
            &format!("{title}: held-out PSNR against training time"),
            &lines,
        )?;
        let mut files = vec![a, b];
        let mark = |k: PointKind| match k {
            PointKind::Auto => Mark::Chosen,
            _ => Mark::Run,
        };
        for (suffix, x_desc, what) in [
            ("psnr_params", "trainable parameters (log)", "parameters"),
            (
                "psnr_render",
                "render and score ms per held-out view (log)",
                "render time",
            ),
        ] {
            let by_params = suffix == "psnr_params";
            let x_of = |p: &FrontierPoint| {
                if by_params {
                    p.parameters as f64
                } else {
                    p.render_ms
                }
            };
            let mut points: Vec<Scatter> = self
                .points
                .iter()
                .filter(|p| x_of(p) > 0.0 && p.psnr.is_finite())
                .map(|p| Scatter {
                    label: p.label.clone(),
                    x: x_of(p),
                    y: p.psnr,
                    mark: mark(p.kind),
                })
                .collect();
            points.extend(self.peers.iter().filter_map(|p| {
                let x = if by_params {
                    p.parameters.map(|n| n as f64)
                } else {
                    p.render_ms
                };
                x.map(|x| Scatter {
                    label: format!("{} ({:.0} s)", p.name, p.seconds),
                    x,
                    y: p.psnr,
                    mark: Mark::Peer,
                })
            }));
            let mut front: Vec<(f64, f64)> = self
                .points
                .iter()
                .filter(|p| {
                    if by_params {
                        p.front_parameters
                    } else {
                        p.front_render
                    }
                })
                .map(|p| (x_of(p), p.psnr))
                .filter(|&(x, y)| x > 0.0 && y.is_finite())
                .collect();
            front.sort_by(|a, b| a.0.total_cmp(&b.0));
            let (a, b) = charts::scatter_chart(
                &name(suffix),
                &format!("{title}: held-out PSNR against {what}, same training time"),
                x_desc,
                "held-out PSNR (dB)",
                &points,
                &front,
            )?;
            files.push(a);
            files.push(b);
        }
        Ok(files)
    }
}

/// Trains the sweep `opts` asks for on `train`, scored on `val`.
pub fn run(
    ctx: &Context,
    train: &Dataset,
    val: &Dataset,
    opts: &FrontierOptions,
    peers: Vec<Peer>,
) -> Result<Frontier> {
    let limits = MemoryLimits::of(ctx.info());
    // The budget term of each automatic size: the rate of probe steps on
    // the images' table, as `vknerf train --size auto` measures it.
    let mut budgets: Vec<(String, u64)> = Vec::new();
    for (_, cfg, kind) in configurations(opts, train, &limits, &|_| None)? {
        if kind == PointKind::Auto {
            let cfg = opts.quality.device_config(cfg, ctx);
            let mut model = crate::nerf::model::new_model(ctx, train, &cfg, 0)?;
            let samples = crate::nerf::run::budget_samples(model.as_mut(), opts.quality.seconds)?;
            eprintln!(
                "frontier: {}: {:.1}M samples in {} s at the rate of probe steps",
                cfg.preset,
                samples as f64 / 1e6,
                opts.quality.seconds
            );
            budgets.push((cfg.preset.clone(), samples));
        }
    }
    let by_preset = |p: &str| budgets.iter().find(|(q, _)| q == p).map(|b| b.1);
    let configs = configurations(opts, train, &limits, &by_preset)?;
    let labelled: Vec<(String, ModelConfig)> = configs
        .iter()
        .map(|(l, c, _)| (l.clone(), c.clone()))
        .collect();
    for (label, cfg, _) in &configs {
        eprintln!("frontier: {label}: {} parameters", cfg.parameter_count());
    }
    let runs = quality::run_configs(ctx, train, val, &opts.quality, labelled)?;
    Ok(Frontier::of(runs, &configs, peers))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(label: &str, kind: PointKind, log2: u32, parameters: u64, psnr: f64) -> FrontierPoint {
        FrontierPoint {
            label: label.into(),
            preset: "instant_ngp".into(),
            kind,
            log2_table: Some(log2),
            levels: Some(16),
            width: Some(64),
            parameters,
            seconds: 300.0,
            psnr,
            render_ms: 400.0,
            front_parameters: false,
            front_render: false,
        }
    }

    fn sweep(points: Vec<FrontierPoint>) -> Frontier {
        let runs = points
            .iter()
            .map(|p| QualityRun {
                label: p.label.clone(),
                preset: p.preset.clone(),
                log2_hashmap_size: p.log2_table.unwrap_or(0),
                parameters: p.parameters,
                points: Vec::new(),
                stage_ms: Vec::new(),
                samples_per_second: crate::bench::Spread::of(&[1.0]),
                eval_seconds: crate::bench::Spread::of(&[1.0]),
                render_ms: None,
            })
            .collect();
        Frontier::from_points(runs, points, Vec::new())
    }

    #[test]
    fn a_merge_replaces_a_rerun_point_and_rechecks_auto() {
        let base = sweep(vec![
            point("auto (2^15)", PointKind::Auto, 15, 1_000_000, 27.0),
            point("2^17", PointKind::Fixed, 17, 5_000_000, 28.5),
            point("2^19", PointKind::Fixed, 19, 10_000_000, 28.0),
        ]);
        let c = &base.auto_checks[0];
        assert!(!c.meets);
        assert!(c.verdict.contains("cannot be met"), "{}", c.verdict);
        assert!(
            c.verdict.contains("more than 0.5 dB below"),
            "{}",
            c.verdict
        );
        // auto rerun on a quiet machine, and a new size.
        let rerun = sweep(vec![
            point("auto (2^15)", PointKind::Auto, 15, 1_000_000, 28.2),
            point("2^13", PointKind::Fixed, 13, 300_000, 25.0),
        ]);
        let merged = base.merge(rerun);
        let labels: Vec<_> = merged.points.iter().map(|p| p.label.as_str()).collect();
        assert_eq!(labels, ["auto (2^15)", "2^17", "2^19", "2^13"]);
        assert_eq!(merged.runs.len(), 4);
        assert_eq!(merged.points[0].psnr, 28.2);
        let c = &merged.auto_checks[0];
        assert!((c.delta_db + 0.3).abs() < 1e-9, "{}", c.delta_db);
        assert!(c.meets, "{}", c.verdict);
        assert!(merged.points[0].front_parameters && merged.points[3].front_parameters);
        assert!(!merged.points[2].front_parameters);
        // The rule changed and chose 2^17: the old auto run stays as the
        // 2^15 it trained, the new one is the preset's only auto point.
        let newer = sweep(vec![point(
            "auto (2^17)",
            PointKind::Auto,
            17,
            5_000_000,
            28.4,
        )]);
        let merged = merged.merge(newer);
        let labels: Vec<_> = merged.points.iter().map(|p| p.label.as_str()).collect();
        assert_eq!(
            labels,
            ["instant_ngp 2^15", "2^17", "2^19", "2^13", "auto (2^17)"]
        );
        assert_eq!(merged.runs[0].label, "instant_ngp 2^15");
        assert_eq!(merged.points[0].kind, PointKind::Fixed);
        let autos = merged.points.iter().filter(|p| p.kind == PointKind::Auto);
        assert_eq!(autos.count(), 1);
        assert_eq!(merged.auto_checks.len(), 1);
        assert_eq!(merged.auto_checks[0].auto.0, "auto (2^17)");
    }

    #[test]
    fn the_front_keeps_what_nothing_beats() {
        let pts = [
            (1.0, 20.0),
            (2.0, 25.0),
            (3.0, 24.0),
            (4.0, 26.0),
            (2.0, 22.0),
        ];
        assert_eq!(pareto(&pts), vec![true, true, false, true, false]);
        // Ties: the cheaper of two equal PSNRs.
        assert_eq!(pareto(&[(1.0, 5.0), (2.0, 5.0)]), vec![true, false]);
    }
}
