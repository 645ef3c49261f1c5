//! `vknerf-bench stability`: where each method breaks. Every cell of the
//! table is one `vknerf train` run, a child process of exactly the command
//! line the table records (the `vknerf` binary beside `vknerf-bench`), with
//! one fixed budget (`--seconds S`), one seed and one set of held-out
//! views; its held-out PSNR and SSIM (and, with `--refine-poses`, the pose
//! error before and after refinement) are read from the run's
//! `metrics.json`. A cell that fails (a watchdog stops it, an error, a run
//! past its wall-time limit) keeps its row, with the failure's message.
//!
//! The pure parts (the cell list of each axis, the command lines, the
//! markdown, the JSON) are here and tested without a device; the runner
//! ([`run`]) spawns the children. See docs/stability.md.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A scene of the study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scene {
    /// The NeRF synthetic lego scene (`--lego PATH`), at `--downscale`.
    Lego,
    /// vknerf's generated scene, written by the bench from a fixed seed.
    Generated,
}

impl Scene {
    /// Both scenes, in the table's order.
    pub const ALL: [Scene; 2] = [Scene::Lego, Scene::Generated];

    /// The name on the command line and in the table.
    pub fn name(self) -> &'static str {
        match self {
            Scene::Lego => "lego",
            Scene::Generated => "generated",
        }
    }

    /// Parses `lego` or `generated`.
    pub fn parse(s: &str) -> Result<Scene> {
        Scene::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                Error::Invalid(format!("--scenes: unknown scene '{s}'; lego, generated"))
            })
    }
}

/// An axis (a group of rows) of the study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// Training views: 4, 8, 25 and all 100.
    Views,
    /// Pose noise (degrees, % of the camera distance), without and with
    /// `--refine-poses`.
    Poses,
    /// The shiny generated scene: SH degree 4, 2, and no direction.
    Specular,
    /// Image noise, and exposure spread without and with appearance codes.
    Appearance,
    /// Every preset that applies to a static bounded scene.
    Presets,
}

impl Axis {
    /// Every axis, in the table's order.
    pub const ALL: [Axis; 5] = [
        Axis::Views,
        Axis::Poses,
        Axis::Specular,
        Axis::Appearance,
        Axis::Presets,
    ];

    /// The name on the command line and in the table.
    pub fn name(self) -> &'static str {
        match self {
            Axis::Views => "views",
            Axis::Poses => "poses",
            Axis::Specular => "specular",
            Axis::Appearance => "appearance",
            Axis::Presets => "presets",
        }
    }

    /// Parses an axis name.
    pub fn parse(s: &str) -> Result<Axis> {
        Axis::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "--axes: unknown axis '{s}'; views, poses, specular, appearance, presets"
                ))
            })
    }
}

/// Training-view counts of the views axis (the last, the whole split, is
/// the baseline run).
pub const VIEW_COUNTS: [usize; 4] = [4, 8, 25, 100];
/// Pose noise of the poses axis: (degrees, % of the camera distance).
pub const POSE_NOISE: [(f32, f32); 4] = [(0.0, 0.0), (1.0, 1.0), (3.0, 3.0), (5.0, 5.0)];
/// The image-noise cell's sigma: 0.05 of the full range (13 of 255) is a
/// phone camera's noise at a high ISO; the noisy photos' PSNR against the
/// clean ones is -20 log10(0.05) = 26 dB, about the clean model's held-out
/// PSNR in the budget, so the noise is an error of the same size as the
/// model's own.
pub const IMAGE_NOISE_SIGMA: f32 = 0.05;
/// The exposure cells' range of factors (log-uniform).
pub const EXPOSURE_SPREAD: (f32, f32) = (0.5, 1.5);
/// Code width of the appearance cell (`--appearance 8`: a brightness needs
/// one dimension; 8 is the smallest that leaves white balance room).
pub const APPEARANCE_DIMS: u32 = 8;
/// Presets of the presets axis (every one of `vknerf presets` that applies
/// to a static bounded scene; see [`PRESET_NOTES`]).
pub const PRESETS: [&str; 7] = [
    "instant_ngp",
    "instant_ngp_mip",
    "demo",
    "nerf",
    "mip_nerf",
    "siren",
    "fourier",
];
/// The presets left out, with the reason (written into the table's notes).
pub const PRESET_NOTES: [(&str, &str); 1] = [(
    "nerfies",
    "needs a moving capture (per-image warp codes over time ids and static background \
     points); these scenes are static",
)];
/// The generated scene's views and size (`vknerf generate --views 100`: the
/// same view counts apply as to lego's 100-view train split).
pub const GENERATED_VIEWS: usize = 100;

/// The data set a cell trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Data {
    /// Lego.
    Lego,
    /// The generated scene.
    Generated,
    /// The generated scene with `--specular`.
    GeneratedSpecular,
}

/// What the study runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StabilityOptions {
    /// Training seconds of every cell (`vknerf train --seconds`).
    pub seconds: f64,
    /// Lego's folder.
    pub lego: PathBuf,
    /// Lego's `--downscale` (8: 100 x 100 pixels).
    pub lego_downscale: u32,
    /// The generated scene's image side (`vknerf generate --size`).
    pub generated_size: u32,
    /// `--seed` of every run and of the generated scene's cameras.
    pub seed: u64,
    /// Lego's held-out views: every N-th of its val split (`--eval-every`).
    pub lego_eval_every: usize,
    /// The generated scene's held-out views: every N-th of its val split.
    pub generated_eval_every: usize,
    /// The axes run.
    pub axes: Vec<Axis>,
    /// The scenes run.
    pub scenes: Vec<Scene>,
    /// Only the cells whose setting contains this (`None`: every cell).
    pub filter: Option<String>,
    /// The presets axis' presets (a subset of [`PRESETS`]; empty: all). A
    /// preset left out is named in the report's notes.
    #[serde(default)]
    pub presets: Vec<String>,
    /// Reuse every run of `work` that already has a `metrics.json` (a run
    /// of the same options is assumed: use a fresh `work` after changing
    /// them), so a long study can be stopped and finished later.
    #[serde(default)]
    pub resume: bool,
    /// Where the generated scenes and the runs' outputs go.
    pub work: PathBuf,
}

impl StabilityOptions {
    /// The defaults with `lego`, `work` and a budget of `seconds`: lego at
    /// `--downscale 8`, the generated scene at 64 px, seed 0, every axis and
    /// scene, 5 held-out views of lego's 100 (every 20th) and 5 of the
    /// generated scene's 25 (every 5th): the dense presets' evaluation is
    /// the study's costliest part (docs/stability.md).
    pub fn new(lego: PathBuf, work: PathBuf, seconds: f64) -> Self {
        StabilityOptions {
            seconds,
            lego,
            lego_downscale: 8,
            generated_size: 64,
            seed: 0,
            lego_eval_every: 20,
            generated_eval_every: 5,
            axes: Axis::ALL.to_vec(),
            scenes: Scene::ALL.to_vec(),
            filter: None,
            presets: Vec::new(),
            resume: false,
            work,
        }
    }

    /// The `vknerf-bench` arguments that run this study again (the work
    /// folder aside).
    pub fn bench_args(&self) -> Vec<String> {
        let join = |v: Vec<&str>| v.join(",");
        let mut a = vec![
            "stability".to_string(),
            "--seconds".into(),
            self.seconds.to_string(),
            "--scenes".into(),
            join(self.scenes.iter().map(|s| s.name()).collect()),
            "--axes".into(),
            join(self.axes.iter().map(|a| a.name()).collect()),
            "--lego".into(),
            self.lego.display().to_string(),
            "--downscale".into(),
            self.lego_downscale.to_string(),
            "--size".into(),
            self.generated_size.to_string(),
            "--seed".into(),
            self.seed.to_string(),
        ];
        if let Some(f) = &self.filter {
            a.extend(["--filter".into(), f.clone()]);
        }
        if !self.presets.is_empty() {
            a.extend(["--presets".into(), self.presets.join(",")]);
        }
        a
    }

    /// The folder of a data set (lego's own, or the generated one's under
    /// `work`).
    pub fn data_dir(&self, data: Data) -> PathBuf {
        match data {
            Data::Lego => self.lego.clone(),
            Data::Generated => self.work.join("generated"),
            Data::GeneratedSpecular => self.work.join("generated_specular"),
        }
    }

    /// The arguments after `vknerf` that write a generated data set (`None`
    /// for lego).
    pub fn generate_args(&self, data: Data) -> Option<Vec<String>> {
        if data == Data::Lego {
            return None;
        }
        let mut a = vec![
            "generate".to_string(),
            "--out".into(),
            self.data_dir(data).display().to_string(),
            "--views".into(),
            GENERATED_VIEWS.to_string(),
            "--size".into(),
            self.generated_size.to_string(),
            "--seed".into(),
            self.seed.to_string(),
        ];
        if data == Data::GeneratedSpecular {
            a.push("--specular".into());
        }
        Some(a)
    }

    /// The arguments after `vknerf` that train `cell` (its output under
    /// `work/runs/SCENE/RUN`).
    pub fn train_args(&self, cell: &Cell) -> Vec<String> {
        let mut a = vec![
            "train".to_string(),
            "--data".into(),
            self.data_dir(cell.data).display().to_string(),
            "--out".into(),
            self.work
                .join("runs")
                .join(cell.scene.name())
                .join(cell.run_name())
                .display()
                .to_string(),
            "--seconds".into(),
            self.seconds.to_string(),
            "--seed".into(),
            self.seed.to_string(),
            "--eval-every".into(),
            match cell.scene {
                Scene::Lego => self.lego_eval_every,
                Scene::Generated => self.generated_eval_every,
            }
            .to_string(),
            "--log-every".into(),
            "0".into(),
        ];
        if cell.scene == Scene::Lego {
            a.extend(["--downscale".into(), self.lego_downscale.to_string()]);
        }
        a.extend(cell.flags.iter().cloned());
        a
    }
}

/// One row of the table before it is run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// The scene.
    pub scene: Scene,
    /// The axis.
    pub axis: Axis,
    /// The setting, as the table shows it.
    pub setting: String,
    /// The setting in a few characters (the chart's axis labels).
    pub short: String,
    /// The data set trained on.
    pub data: Data,
    /// `vknerf train` flags beyond the common ones (empty: the baseline,
    /// instant_ngp on every view, clean).
    pub flags: Vec<String>,
}

impl Cell {
    /// The run's folder name: its flags joined (`baseline` for none), the
    /// data set's suffix first for the specular scene. Two cells with the
    /// same data and flags share a run.
    pub fn run_name(&self) -> String {
        let flags: String = self
            .flags
            .iter()
            .map(|f| {
                f.trim_start_matches("--")
                    .chars()
                    .map(|c| {
                        if c.is_ascii_alphanumeric() || c == '.' {
                            c
                        } else {
                            '_'
                        }
                    })
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("_");
        let flags = if flags.is_empty() {
            "baseline".to_string()
        } else {
            flags
        };
        match self.data {
            Data::GeneratedSpecular => format!("specular_{flags}"),
            _ => flags,
        }
    }
}

fn cell(scene: Scene, axis: Axis, label: (&str, &str), data: Data, flags: &[&str]) -> Cell {
    Cell {
        scene,
        axis,
        setting: label.0.into(),
        short: label.1.into(),
        data,
        flags: flags.iter().map(|f| f.to_string()).collect(),
    }
}

/// The cells of `axis` on `scene`, in the table's order. The specular axis
/// is the generated scene's only (lego's materials are its own); its first
/// row is the diffuse scene's baseline for reference.
pub fn cells(scene: Scene, axis: Axis) -> Vec<Cell> {
    let base = match scene {
        Scene::Lego => Data::Lego,
        Scene::Generated => Data::Generated,
    };
    let mut out = Vec::new();
    match axis {
        Axis::Views => {
            for n in VIEW_COUNTS {
                let n_s = n.to_string();
                if n == GENERATED_VIEWS {
                    out.push(cell(scene, axis, (&format!("{n} (all)"), &n_s), base, &[]));
                } else {
                    out.push(cell(
                        scene,
                        axis,
                        (&n_s, &n_s),
                        base,
                        &["--train-views", &n_s],
                    ));
                }
            }
        }
        Axis::Poses => {
            for (deg, pct) in POSE_NOISE {
                let noise = format!("{deg},{pct}");
                let mut plain = vec!["--perturb-poses", noise.as_str()];
                if deg == 0.0 && pct == 0.0 {
                    plain.clear();
                }
                let label = format!("{deg} deg, {pct}%");
                let short = format!("{deg}/{pct}");
                out.push(cell(scene, axis, (&label, &short), base, &plain));
                let mut refined = plain.clone();
                refined.push("--refine-poses");
                out.push(cell(
                    scene,
                    axis,
                    (&format!("{label}, refined"), &format!("{short} R")),
                    base,
                    &refined,
                ));
            }
        }
        Axis::Specular => {
            if scene == Scene::Generated {
                out.push(cell(
                    scene,
                    axis,
                    ("diffuse scene, SH 4", "diffuse"),
                    base,
                    &[],
                ));
                let s = Data::GeneratedSpecular;
                out.push(cell(scene, axis, ("shiny, SH 4", "SH 4"), s, &[]));
                out.push(cell(
                    scene,
                    axis,
                    ("shiny, SH 2", "SH 2"),
                    s,
                    &["--sh-degree", "2"],
                ));
                out.push(cell(
                    scene,
                    axis,
                    ("shiny, no direction", "no dir"),
                    s,
                    &["--no-view-dirs"],
                ));
            }
        }
        Axis::Appearance => {
            let sigma = IMAGE_NOISE_SIGMA.to_string();
            let spread = format!("{},{}", EXPOSURE_SPREAD.0, EXPOSURE_SPREAD.1);
            let dims = APPEARANCE_DIMS.to_string();
            out.push(cell(scene, axis, ("clean", "clean"), base, &[]));
            out.push(cell(
                scene,
                axis,
                (&format!("image noise {sigma}"), "noise"),
                base,
                &["--image-noise", &sigma],
            ));
            let label = format!("exposure [{}, {}]", EXPOSURE_SPREAD.0, EXPOSURE_SPREAD.1);
            let flags = ["--exposure-spread", spread.as_str()];
            out.push(cell(scene, axis, (&label, "exposure"), base, &flags));
            out.push(cell(
                scene,
                axis,
                (&format!("{label}, appearance {dims}"), "exp+codes"),
                base,
                &["--exposure-spread", &spread, "--appearance", &dims],
            ));
        }
        Axis::Presets => {
            for p in PRESETS {
                let flags: &[&str] = if p == "instant_ngp" {
                    &[]
                } else {
                    &["--preset", p]
                };
                let short = p.replace("instant_ngp", "ngp");
                out.push(cell(scene, axis, (p, &short), base, flags));
            }
        }
    }
    out
}

/// Every cell of `opts`'s scenes and axes, axis by axis, scene by scene
/// (those whose setting contains `opts.filter`, if given).
pub fn plan(opts: &StabilityOptions) -> Vec<Cell> {
    // Axis-major, so the slow dense presets (the last axis) come last.
    let mut out = Vec::new();
    for &a in &opts.axes {
        for &s in &opts.scenes {
            out.extend(
                cells(s, a)
                    .into_iter()
                    .filter(|c| opts.filter.as_deref().is_none_or(|f| c.setting.contains(f)))
                    .filter(|c| {
                        c.axis != Axis::Presets
                            || opts.presets.is_empty()
                            || opts.presets.contains(&c.setting)
                    }),
            );
        }
    }
    out
}

/// The program name the recorded command lines start with: the `vknerf`
/// binary beside `vknerf-bench` (the report's notes give its path).
pub const PROGRAM: &str = "vknerf";

/// The distinct runs of `cells` (cells with the same data set and flags share
/// one), in first-seen order.
pub fn distinct_runs(opts: &StabilityOptions, cells: &[Cell]) -> usize {
    let mut seen = std::collections::HashSet::new();
    cells
        .iter()
        .filter(|c| seen.insert((c.scene, opts.train_args(c))))
        .count()
}

/// A command line as a shell reads it: arguments with anything but
/// `[A-Za-z0-9_./,=:-]` single-quoted.
pub fn shell_line(program: &str, args: &[String]) -> String {
    std::iter::once(program.to_string())
        .chain(args.iter().map(|a| {
            let plain = !a.is_empty()
                && a.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "_./,=:-".contains(c));
            if plain {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        }))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Mean pose error (`metrics.json`'s `pose_refinement.given` / `.refined`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseErr {
    /// Mean rotation error, degrees.
    pub rotation_degrees: f64,
    /// Mean translation error, % of the camera distance.
    pub translation_percent: f64,
}

/// One row of the table, run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// The cell.
    pub cell: Cell,
    /// The command that wrote its data set (the generated scene), if any.
    pub generate: Option<String>,
    /// The command that reproduces it.
    pub command: String,
    /// Held-out PSNR, dB.
    pub psnr: Option<f64>,
    /// Held-out SSIM.
    pub ssim: Option<f64>,
    /// Training steps in the budget.
    pub steps: Option<u64>,
    /// Training seconds (the budget, kernel compiles excluded).
    pub train_seconds: Option<f64>,
    /// Pose error of the given (perturbed) training cameras.
    pub pose_given: Option<PoseErr>,
    /// Pose error after refinement.
    pub pose_refined: Option<PoseErr>,
    /// The failure, if the run failed: a watchdog's or an error's message.
    pub error: Option<String>,
    /// Wall seconds of the child process (0 for a cell that shares an
    /// earlier cell's run).
    pub wall_seconds: f64,
    /// The device the run reported.
    pub device: Option<String>,
    /// The commit of the binary that ran it (its metrics.json's); absent in
    /// rows recorded before it was kept, whose commit is the report's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub git_commit: Option<String>,
}

impl CellResult {
    /// Reads a finished run's `metrics.json` (`metrics`) into the row; a
    /// run without a held-out score is a failure.
    pub fn from_metrics(
        cell: Cell,
        generate: Option<String>,
        command: String,
        metrics: &serde_json::Value,
        wall_seconds: f64,
    ) -> CellResult {
        let f = |k: &str| metrics.get(k).and_then(|v| v.as_f64());
        let pose = |k: &str| {
            let p = metrics.get("pose_refinement")?.get(k)?;
            Some(PoseErr {
                rotation_degrees: p.get("rotation_degrees")?.as_f64()?,
                translation_percent: p.get("translation_percent")?.as_f64()?,
            })
        };
        let mut error = metrics
            .get("error")
            .and_then(|e| e.as_str())
            .map(String::from);
        let psnr = f("psnr");
        if error.is_none() && psnr.is_none() {
            error = Some("the run wrote no held-out score (psnr) to metrics.json".into());
        }
        CellResult {
            cell,
            generate,
            command,
            psnr,
            ssim: f("ssim"),
            steps: metrics.get("steps").and_then(|v| v.as_u64()),
            train_seconds: f("train_seconds"),
            pose_given: pose("given"),
            pose_refined: pose("refined"),
            error,
            wall_seconds,
            device: metrics
                .get("device")
                .and_then(|v| v.as_str())
                .map(String::from),
            git_commit: metrics
                .get("git_commit")
                .and_then(|v| v.as_str())
                .map(String::from),
        }
    }

    /// A row whose run failed with `error` (no figures).
    pub fn failed(
        cell: Cell,
        generate: Option<String>,
        command: String,
        error: String,
        wall_seconds: f64,
    ) -> CellResult {
        CellResult {
            cell,
            generate,
            command,
            psnr: None,
            ssim: None,
            steps: None,
            train_seconds: None,
            pose_given: None,
            pose_refined: None,
            error: Some(error),
            wall_seconds,
            device: None,
            git_commit: None,
        }
    }
}

/// The whole study: what was run and every row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StabilityReport {
    /// Always `stability`.
    pub suite: String,
    /// UTC time of the end of the run.
    pub date: String,
    /// The bench's commit.
    pub git_commit: String,
    /// The options.
    pub options: StabilityOptions,
    /// Notes: presets left out and why, the shared baseline.
    pub notes: Vec<String>,
    /// Wall seconds of the whole study.
    pub wall_seconds: f64,
    /// Every row, in the table's order.
    pub cells: Vec<CellResult>,
}

impl StabilityReport {
    /// Parses a report that [`StabilityReport::to_json`] wrote (`path`
    /// names the file in errors).
    pub fn from_json(path: &Path, text: &str) -> Result<StabilityReport> {
        serde_json::from_str(text).map_err(|e| {
            Error::Invalid(format!(
                "{}: not a stability report (vknerf-bench stability's stability.json): {e}",
                path.display()
            ))
        })
    }

    /// Adds `other`'s rows (a study of other cells, e.g. the presets that
    /// were left out): a row of the same scene, axis and setting is
    /// replaced, a new one goes after the last row of its scene and axis.
    /// Each row keeps its own commit (a row without one gets its report's);
    /// the options' axes, scenes and presets become the union, the notes
    /// follow them, the date is the later one and the wall time the sum.
    pub fn merge(&mut self, other: StabilityReport) {
        for c in &mut self.cells {
            c.git_commit.get_or_insert_with(|| self.git_commit.clone());
        }
        for mut c in other.cells {
            c.git_commit.get_or_insert_with(|| other.git_commit.clone());
            let same = |d: &CellResult| {
                d.cell.scene == c.cell.scene
                    && d.cell.axis == c.cell.axis
                    && d.cell.setting == c.cell.setting
            };
            if let Some(i) = self.cells.iter().position(same) {
                self.cells[i] = c;
                continue;
            }
            let at = self
                .cells
                .iter()
                .rposition(|d| d.cell.scene == c.cell.scene && d.cell.axis == c.cell.axis)
                .or_else(|| {
                    self.cells
                        .iter()
                        .rposition(|d| d.cell.scene == c.cell.scene)
                })
                .map_or(self.cells.len(), |i| i + 1);
            self.cells.insert(at, c);
        }
        let o = &mut self.options;
        for a in other.options.axes {
            if !o.axes.contains(&a) {
                o.axes.push(a);
            }
        }
        for sc in other.options.scenes {
            if !o.scenes.contains(&sc) {
                o.scenes.push(sc);
            }
        }
        if o.presets.is_empty() || other.options.presets.is_empty() {
            o.presets.clear();
        } else {
            let union: Vec<String> = PRESETS
                .iter()
                .filter(|p| {
                    o.presets
                        .iter()
                        .chain(&other.options.presets)
                        .any(|q| q == *p)
                })
                .map(|p| p.to_string())
                .collect();
            // Every preset: the default, which the command line leaves out.
            o.presets = if union.len() == PRESETS.len() {
                Vec::new()
            } else {
                union
            };
        }
        self.notes = notes(&self.options);
        if other.date > self.date {
            self.date = other.date;
        }
        self.wall_seconds += other.wall_seconds;
    }

    /// The report as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("JSON of plain data")
    }
}

/// The notes every report carries.
pub fn notes(opts: &StabilityOptions) -> Vec<String> {
    let mut n: Vec<String> = PRESET_NOTES
        .iter()
        .map(|(p, why)| format!("preset {p} left out: {why}"))
        .collect();
    if opts.axes.contains(&Axis::Presets) && !opts.presets.is_empty() {
        for p in PRESETS
            .iter()
            .filter(|p| !opts.presets.iter().any(|q| q == *p))
        {
            n.push(format!("preset {p} not run in this study (--presets)"));
        }
    }
    n.push(
        "one baseline run (instant_ngp, every view, clean data) is the views axis' 100 (all), \
         the poses axis' 0 deg, 0%, the specular axis' diffuse reference, the appearance \
         axis' clean row and the presets axis' instant_ngp"
            .into(),
    );
    n.push(
        "the specular axis is the generated scene's only (vknerf generate --specular: the \
         same scene with shiny materials); no direction = SH of one band (the constant \
         Y_0^0), the same input for every direction"
            .into(),
    );
    n.push(format!(
        "held-out views (the same in every cell of a scene): lego's val split, the views \
         whose index is a multiple of {} (--eval-every), at --downscale {}; the generated \
         scene's val split, the views whose index is a multiple of {}, at {} px",
        opts.lego_eval_every, opts.lego_downscale, opts.generated_eval_every, opts.generated_size
    ));
    n
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.digits$}"))
}

fn fmt_pose(p: Option<PoseErr>) -> String {
    p.map_or_else(
        || "-".into(),
        |p| {
            format!(
                "{:.2} deg, {:.2}%",
                p.rotation_degrees, p.translation_percent
            )
        },
    )
}

/// "commit X", or for a merged study's rows "commits X (n rows), Y (m
/// rows)".
fn commits(r: &StabilityReport) -> String {
    let mut commits: Vec<(String, usize)> = Vec::new();
    for c in &r.cells {
        let k = c.git_commit.as_deref().unwrap_or(&r.git_commit);
        match commits.iter_mut().find(|e| e.0 == k) {
            Some(e) => e.1 += 1,
            None => commits.push((k.to_string(), 1)),
        }
    }
    match commits.as_slice() {
        [] | [_] => format!("commit {}", r.git_commit),
        many => format!(
            "commits {}",
            many.iter()
                .map(|(k, n)| format!("{k} ({n} rows)"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The report as markdown: a header (budget, held-out views, seed, date,
/// commit, device), then one table per scene (axis, setting, PSNR, SSIM,
/// steps, pose error given and refined, command; a failed cell's message in
/// place of its figures), then the notes.
pub fn format_markdown(r: &StabilityReport) -> String {
    let o = &r.options;
    let device = r
        .cells
        .iter()
        .find_map(|c| c.device.clone())
        .unwrap_or_else(|| "?".into());
    let commit = commits(r);
    let mut s = format!(
        "# Stability\n\n`{}` at {} ({commit}), device {device}: \
         every cell {} s of training (kernel compiles excluded), seed {}, {:.1} min of \
         runs in the invocations that wrote it (a resumed run's reused cells not counted).\n\n",
        shell_line("vknerf-bench", &o.bench_args()),
        r.date,
        o.seconds,
        o.seed,
        r.wall_seconds / 60.0
    );
    for scene in Scene::ALL {
        let rows: Vec<&CellResult> = r.cells.iter().filter(|c| c.cell.scene == scene).collect();
        if rows.is_empty() {
            continue;
        }
        s.push_str(&format!("## {}\n\n", scene.name()));
        let mut scenes: Vec<&str> = Vec::new();
        for g in rows.iter().filter_map(|c| c.generate.as_deref()) {
            if !scenes.contains(&g) {
                scenes.push(g);
            }
        }
        for g in scenes {
            s.push_str(&format!("Scene: `{g}`\n\n"));
        }
        s.push_str(
            "| axis | setting | PSNR (dB) | SSIM | steps | pose error given | pose error refined | command |\n\
             |---|---|---:|---:|---:|---|---|---|\n",
        );
        for c in rows {
            let (psnr, ssim) = match &c.error {
                Some(e) => (
                    format!("failed: {}", e.replace('|', "\\|").replace('\n', " ")),
                    "-".into(),
                ),
                None => (fmt_opt(c.psnr, 2), fmt_opt(c.ssim, 4)),
            };
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | `{}` |\n",
                c.cell.axis.name(),
                c.cell.setting,
                psnr,
                ssim,
                c.steps.map_or_else(|| "-".into(), |n| n.to_string()),
                fmt_pose(c.pose_given),
                fmt_pose(c.pose_refined),
                c.command
            ));
        }
        s.push('\n');
    }
    s.push_str("Notes:\n");
    for n in &r.notes {
        s.push_str(&format!("- {n}\n"));
    }
    s
}

/// The chart: one panel per axis, held-out PSNR per setting, a line per
/// scene (failed cells left out of the line), as `stem.png` and `stem.svg`.
pub fn write_chart(stem: &Path, r: &StabilityReport) -> Result<(PathBuf, PathBuf)> {
    use super::charts::{panel_chart, Panel};
    let mut panels = Vec::new();
    for axis in Axis::ALL {
        let rows: Vec<&CellResult> = r.cells.iter().filter(|c| c.cell.axis == axis).collect();
        if rows.is_empty() {
            continue;
        }
        let mut settings: Vec<String> = Vec::new();
        let mut shorts: Vec<String> = Vec::new();
        for c in &rows {
            if !settings.contains(&c.cell.setting) {
                settings.push(c.cell.setting.clone());
                shorts.push(c.cell.short.clone());
            }
        }
        // Every scene in every panel (a scene without cells there draws no
        // line), so each keeps its colour across the panels.
        let series = Scene::ALL
            .iter()
            .map(|&s| {
                let values = settings
                    .iter()
                    .map(|set| {
                        rows.iter()
                            .find(|c| c.cell.scene == s && &c.cell.setting == set)
                            .and_then(|c| c.psnr.filter(|_| c.error.is_none()))
                    })
                    .collect();
                (s.name().to_string(), values)
            })
            .collect();
        panels.push(Panel {
            title: axis.name().into(),
            categories: shorts,
            series,
        });
    }
    let title = format!(
        "held-out PSNR, {} s per cell ({})",
        r.options.seconds,
        commits(r)
    );
    panel_chart(stem, &title, "held-out PSNR (dB)", &panels)
}

/// Writes `stability.json`, `stability.md` and `stability.png` (and
/// `.svg`) into `out`, atomically; returns the files.
pub fn write_outputs(out: &Path, r: &StabilityReport) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).map_err(|source| Error::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let json = out.join("stability.json");
    crate::io::write_atomic(&json, r.to_json().as_bytes())?;
    let md = out.join("stability.md");
    crate::io::write_atomic(&md, format_markdown(r).as_bytes())?;
    let (png, svg) = write_chart(&out.join("stability"), r)?;
    Ok(vec![json, md, png, svg])
}

/// A child process's wall-time limit: ten times the budget plus half an
/// hour (kernel compiles, a dense preset's evaluation, which took over ten
/// minutes for 10 lego views at 100 px on a loaded 2-core CPU, a step that
/// overruns the budget); a run past it is killed and its cell fails.
pub fn wall_limit(seconds: f64) -> Duration {
    Duration::from_secs_f64(10.0 * seconds + 1800.0)
}

/// Runs `program args`, its output into `log`, killed after `limit`.
/// Returns the exit success and the last line it wrote to stderr.
fn run_child(
    program: &Path,
    args: &[String],
    log: &Path,
    limit: Duration,
) -> Result<(bool, String)> {
    if let Some(dir) = log.parent() {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let io = |source| Error::Io {
        path: log.to_path_buf(),
        source,
    };
    let file = std::fs::File::create(log).map_err(io)?;
    let err_path = log.with_extension("stderr.txt");
    let err_file = std::fs::File::create(&err_path).map_err(io)?;
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err_file)
        .spawn()
        .map_err(|e| Error::Invalid(format!("cannot start {}: {e}", program.display())))?;
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().map_err(io)? {
            break Some(s);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    let last = stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .to_string();
    match status {
        Some(s) => Ok((
            s.success(),
            if last.is_empty() {
                format!("exit status {s}")
            } else {
                last
            },
        )),
        None => Ok((
            false,
            format!("killed after {:.0} s of wall time", limit.as_secs_f64()),
        )),
    }
}

/// Runs the study with the `vknerf` binary `vknerf`: writes the generated
/// scenes its cells need, runs each distinct training run once (cells with
/// the same command share it), and returns the report; `progress` sees each
/// row as it is done. A failed run is a failed row, never an error; only a
/// failure to write a generated scene (every one of its cells would fail)
/// or to start a process stops the study.
pub fn run(
    vknerf: &Path,
    opts: &StabilityOptions,
    mut progress: impl FnMut(usize, usize, &CellResult),
) -> Result<StabilityReport> {
    let start = Instant::now();
    let program = PROGRAM;
    let cells = plan(opts);
    let mut generated: HashMap<Data, std::result::Result<String, String>> = HashMap::new();
    let mut done: HashMap<Vec<String>, CellResult> = HashMap::new();
    let mut results = Vec::new();
    for (i, c) in cells.iter().enumerate() {
        let gen_args = opts.generate_args(c.data);
        let gen_line = gen_args.as_ref().map(|a| shell_line(program, a));
        let train = opts.train_args(c);
        let line = shell_line(program, &train);
        let gen_state = match &gen_args {
            None => Ok(String::new()),
            Some(a) => generated
                .entry(c.data)
                .or_insert_with(|| {
                    let dir = opts.data_dir(c.data);
                    let _ = std::fs::remove_dir_all(&dir);
                    let log = opts.work.join(format!("{}.log", c.run_name()));
                    match run_child(vknerf, a, &log, wall_limit(opts.seconds)) {
                        Ok((true, _)) => Ok(String::new()),
                        Ok((false, e)) => Err(format!("vknerf generate failed: {e}")),
                        Err(e) => Err(e.to_string()),
                    }
                })
                .clone(),
        };
        let row = if let Err(e) = gen_state {
            CellResult::failed(c.clone(), gen_line, line, e, 0.0)
        } else if let Some(prev) = done.get(&train) {
            CellResult {
                cell: c.clone(),
                wall_seconds: 0.0,
                ..prev.clone()
            }
        } else {
            let out = opts
                .work
                .join("runs")
                .join(c.scene.name())
                .join(c.run_name());
            let t = Instant::now();
            let reuse = opts.resume && out.join("metrics.json").is_file();
            let (ok, last) = if reuse {
                (true, String::new())
            } else {
                let _ = std::fs::remove_dir_all(&out);
                run_child(
                    vknerf,
                    &train,
                    // Not `with_extension`: run names hold dots (`image_noise_0.05`).
                    &out.with_file_name(format!("{}.log", c.run_name())),
                    wall_limit(opts.seconds),
                )?
            };
            let wall = t.elapsed().as_secs_f64();
            let metrics = std::fs::read_to_string(out.join("metrics.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
            let row = match metrics {
                Some(m) if ok || m.get("error").is_some() => {
                    CellResult::from_metrics(c.clone(), gen_line, line, &m, wall)
                }
                _ => CellResult::failed(c.clone(), gen_line, line, last, wall),
            };
            done.insert(train, row.clone());
            row
        };
        progress(i + 1, cells.len(), &row);
        results.push(row);
    }
    Ok(StabilityReport {
        suite: "stability".into(),
        date: crate::io::utc_now(),
        git_commit: crate::io::GIT_COMMIT.into(),
        options: opts.clone(),
        notes: {
            let mut n = notes(opts);
            n.push(format!(
                "`vknerf` in the commands is {} (the binary beside vknerf-bench)",
                vknerf.display()
            ));
            n
        },
        wall_seconds: start.elapsed().as_secs_f64(),
        cells: results,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> StabilityOptions {
        StabilityOptions::new("/data/lego".into(), "/w".into(), 45.0)
    }

    #[test]
    fn presets_choose_the_presets_axis_cells_and_are_noted() {
        let mut o = opts();
        o.presets = vec!["instant_ngp".into(), "demo".into()];
        let p = plan(&o);
        // 50 cells, less the 5 presets left out on each scene.
        assert_eq!(p.len(), 40);
        assert!(p
            .iter()
            .filter(|c| c.axis == Axis::Presets)
            .all(|c| o.presets.contains(&c.setting)));
        let n = notes(&o);
        assert!(n
            .iter()
            .any(|l| l == "preset nerf not run in this study (--presets)"));
        assert!(!n.iter().any(|l| l.contains("preset demo not run")));
        assert!(o
            .bench_args()
            .ends_with(&["--presets".into(), "instant_ngp,demo".into()]));
    }

    #[test]
    fn every_axis_has_its_cells() {
        let names = |s, a| -> Vec<String> { cells(s, a).into_iter().map(|c| c.setting).collect() };
        assert_eq!(
            names(Scene::Lego, Axis::Views),
            ["4", "8", "25", "100 (all)"]
        );
        let poses = cells(Scene::Generated, Axis::Poses);
        assert_eq!(poses.len(), 8);
        assert!(poses[0].flags.is_empty());
        assert_eq!(poses[1].flags, ["--refine-poses"]);
        assert_eq!(poses[5].flags, ["--perturb-poses", "3,3", "--refine-poses"]);
        assert!(cells(Scene::Lego, Axis::Specular).is_empty());
        let spec = cells(Scene::Generated, Axis::Specular);
        assert_eq!(spec[0].data, Data::Generated);
        assert!(spec[1..].iter().all(|c| c.data == Data::GeneratedSpecular));
        assert_eq!(spec[3].flags, ["--no-view-dirs"]);
        let app = cells(Scene::Lego, Axis::Appearance);
        assert_eq!(app[1].flags, ["--image-noise", "0.05"]);
        assert_eq!(
            app[3].flags,
            ["--exposure-spread", "0.5,1.5", "--appearance", "8"]
        );
        let presets = cells(Scene::Lego, Axis::Presets);
        assert_eq!(presets.len(), PRESETS.len());
        assert!(!presets.iter().any(|c| c.setting == "nerfies"));
        assert_eq!(presets[3].flags, ["--preset", "nerf"]);
    }

    #[test]
    fn command_lines_reproduce_each_cell() {
        let o = opts();
        let c = &cells(Scene::Lego, Axis::Poses)[5];
        let line = shell_line("vknerf", &o.train_args(c));
        assert_eq!(
            line,
            "vknerf train --data /data/lego --out /w/runs/lego/perturb_poses_3_3_refine_poses \
             --seconds 45 --seed 0 --eval-every 20 --log-every 0 --downscale 8 \
             --perturb-poses 3,3 --refine-poses"
        );
        let g = &cells(Scene::Generated, Axis::Specular)[2];
        assert_eq!(
            shell_line("vknerf", &o.generate_args(g.data).unwrap()),
            "vknerf generate --out /w/generated_specular --views 100 --size 64 --seed 0 --specular"
        );
        assert!(o.generate_args(Data::Lego).is_none());
        assert_eq!(
            shell_line("v", &["a b".into(), "it's".into()]),
            "v 'a b' 'it'\\''s'"
        );
        // The baseline is one run shared by five rows of each scene.
        let all = plan(&o);
        assert_eq!(all.len(), 2 * (4 + 8 + 4 + 7) + 4);
        assert_eq!(distinct_runs(&o, &all), 20 + 23);
    }

    fn report() -> StabilityReport {
        let o = opts();
        let c = cells(Scene::Lego, Axis::Poses).remove(5);
        let m = serde_json::json!({
            "psnr": 21.5, "ssim": 0.81, "steps": 312, "train_seconds": 45.0, "device": "llvmpipe",
            "pose_refinement": {
                "given": {"rotation_degrees": 3.0, "translation_percent": 3.0,
                          "max_rotation_degrees": 3.0, "max_translation_percent": 3.1},
                "refined": {"rotation_degrees": 0.7, "translation_percent": 0.9,
                            "max_rotation_degrees": 2.0, "max_translation_percent": 2.1}
            }
        });
        let ok = CellResult::from_metrics(c.clone(), None, "vknerf train x".into(), &m, 60.0);
        let stopped = serde_json::json!({"error": "colour collapse at step 40 | lower --lr"});
        let bad = CellResult::from_metrics(c, None, "vknerf train y".into(), &stopped, 9.0);
        let g = cells(Scene::Generated, Axis::Views).remove(0);
        let failed = CellResult::failed(
            g,
            Some("vknerf generate z".into()),
            "vknerf train z".into(),
            "killed".into(),
            1.0,
        );
        StabilityReport {
            suite: "stability".into(),
            date: "2026-12-24T10:00:00Z".into(),
            git_commit: "abc1234".into(),
            notes: notes(&o),
            options: o,
            wall_seconds: 120.0,
            cells: vec![ok, bad, failed],
        }
    }

    #[test]
    fn metrics_and_failures_become_rows() {
        let r = report();
        let ok = &r.cells[0];
        assert_eq!(ok.psnr, Some(21.5));
        assert_eq!(ok.steps, Some(312));
        assert_eq!(ok.pose_refined.unwrap().rotation_degrees, 0.7);
        assert!(ok.error.is_none());
        assert!(r.cells[1]
            .error
            .as_deref()
            .unwrap()
            .contains("colour collapse"));
        let none = CellResult::from_metrics(
            r.cells[0].cell.clone(),
            None,
            "c".into(),
            &serde_json::json!({}),
            0.0,
        );
        assert!(none.error.unwrap().contains("no held-out score"));
    }

    #[test]
    fn markdown_has_a_table_per_scene_and_every_failure() {
        let md = format_markdown(&report());
        assert!(md.contains("## lego\n"), "{md}");
        assert!(md.contains("## generated\n"), "{md}");
        assert!(md.contains(
            "| poses | 3 deg, 3%, refined | 21.50 | 0.8100 | 312 | 3.00 deg, 3.00% | 0.70 deg, 0.90% | `vknerf train x` |"
        ), "{md}");
        // A '|' in a message is escaped, so the row keeps its columns.
        assert!(
            md.contains("failed: colour collapse at step 40 \\| lower --lr"),
            "{md}"
        );
        assert!(md.contains("| views | 4 | failed: killed |"), "{md}");
        assert!(md.contains("Scene: `vknerf generate z`"), "{md}");
        assert!(md.contains("preset nerfies left out"), "{md}");
        assert!(md.contains("device llvmpipe"), "{md}");
        assert!(
            md.contains(
                "`vknerf-bench stability --seconds 45 --scenes lego,generated \
                 --axes views,poses,specular,appearance,presets --lego /data/lego --downscale 8 \
                 --size 64 --seed 0` at 2026-12-24T10:00:00Z (commit abc1234)"
            ),
            "{md}"
        );
    }

    #[test]
    fn report_round_trips_through_json() {
        let r = report();
        let back = StabilityReport::from_json(Path::new("s.json"), &r.to_json()).unwrap();
        assert_eq!(back, r);
        let err = StabilityReport::from_json(Path::new("s.json"), "{}")
            .unwrap_err()
            .to_string();
        assert!(err.contains("s.json"), "{err}");
        assert_eq!(Axis::parse("poses").unwrap(), Axis::Poses);
        assert!(Axis::parse("pose")
            .unwrap_err()
            .to_string()
            .contains("views, poses"));
        assert_eq!(Scene::parse("lego").unwrap(), Scene::Lego);
    }

    #[test]
    fn a_merge_adds_rows_after_their_axis_and_keeps_each_commit() {
        let mut base = report();
        base.options.presets = vec!["instant_ngp".into()];
        base.notes = notes(&base.options);
        let mut other = report();
        other.git_commit = "def5678".into();
        other.date = "2026-12-25T10:00:00Z".into();
        other.options.presets = vec!["nerf".into()];
        // A replaced row (lego poses 3 deg, 3%, refined) and a new one
        // (lego poses at another setting).
        let mut new_row = other.cells[0].clone();
        new_row.cell.setting = "9 deg, 9%".into();
        other.cells = vec![other.cells[0].clone(), new_row];
        other.cells[0].psnr = Some(30.0);
        base.merge(other);
        assert_eq!(base.cells.len(), 4);
        assert_eq!(base.cells[0].psnr, Some(30.0));
        assert_eq!(base.cells[0].git_commit.as_deref(), Some("def5678"));
        // The new row after the last lego poses row, before the generated one.
        assert_eq!(base.cells[2].cell.setting, "9 deg, 9%");
        assert_eq!(base.cells[3].cell.scene, Scene::Generated);
        assert_eq!(base.cells[3].git_commit.as_deref(), Some("abc1234"));
        assert_eq!(base.options.presets, vec!["instant_ngp", "nerf"]);
        assert!(base.notes.iter().any(|n| n.contains("preset demo not run")));
        assert!(!base.notes.iter().any(|n| n.contains("preset nerf not run")));
        assert_eq!(base.date, "2026-12-25T10:00:00Z");
        assert_eq!(base.wall_seconds, 240.0);
        let md = format_markdown(&base);
        assert!(
            md.contains("(commits def5678 (2 rows), abc1234 (2 rows))"),
            "{md}"
        );
    }
}
