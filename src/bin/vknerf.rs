//! vknerf: the command-line tool.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vknerf::bench::{self, BenchOptions};
use vknerf::data::{Dataset, Format, LoadOptions, SceneKind, Split};
use vknerf::eval::video::{Ffmpeg, VideoFormat};
use vknerf::geometry;
use vknerf::nerf::checkpoint::{self, Checkpoint, Dtype};
use vknerf::nerf::config::{ModelConfig, PoseRefineConfig};
use vknerf::nerf::model::{self, Model};
use vknerf::nerf::poses;
use vknerf::nerf::run::{self, Budget, TrainObserver};
use vknerf::nerf::scene::ExportFrame;
use vknerf::nerf::train_log::TrainLog;
use vknerf::nerf::trainer::Trainer;
use vknerf::nerf::watchdog::{WatchdogConfig, Watchdogs};
use vknerf::vk::{Context, DeviceArgs};

/// `vknerf train`'s budget when neither `--seconds` nor `--steps` is given.
const DEFAULT_TRAIN_SECONDS: f64 = 120.0;

#[derive(Parser)]
#[command(
    name = "vknerf",
    version,
    about = "Neural radiance fields on Vulkan compute"
)]
struct Cli {
    #[command(flatten)]
    device: DeviceArgs,
    #[command(subcommand)]
    command: Command,
}

/// How to read a dataset: what `train`, `render`, `eval`, `export` and
/// `import` take besides `--data`.
#[derive(clap::Args, Clone)]
struct FormatArgs {
    /// Dataset format: blender, ngp, colmap, llff or nerfies (default: told
    /// from the folder's files).
    #[arg(long)]
    format: Option<Format>,
    /// A COLMAP model folder (cameras, images, points3D .bin or .txt), instead
    /// of DATA/sparse/0, DATA/sparse or DATA.
    #[arg(long)]
    colmap_model: Option<PathBuf>,
    /// Scene kind of a COLMAP or LLFF capture: object, forward or unbounded
    /// (default: decided from the cameras).
    #[arg(long)]
    scene: Option<SceneKind>,
}

impl FormatArgs {
    fn options(&self, downscale: u32) -> LoadOptions {
        LoadOptions {
            downscale,
            format: self.format,
            scene: self.scene,
            colmap_model: self.colmap_model.clone(),
        }
    }
}

/// `--warp`: the deformation field's kind.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum WarpArg {
    /// Nerfies' SE(3) field.
    Se3,
    /// A translation field (Nerfies' ablation).
    Translation,
}

impl WarpArg {
    fn mode(self) -> vknerf::nerf::config::WarpMode {
        match self {
            WarpArg::Se3 => vknerf::nerf::config::WarpMode::Se3,
            WarpArg::Translation => vknerf::nerf::config::WarpMode::Translation,
        }
    }
}

/// `--warp-codes`: what a frame's warp code is.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum WarpCodesArg {
    /// A learned latent code per frame (Nerfies).
    Learned,
    /// A fixed encoding of the frame's capture time (D-NeRF's time input).
    Time,
}

impl WarpCodesArg {
    fn codes(self) -> vknerf::nerf::config::WarpCodes {
        match self {
            WarpCodesArg::Learned => vknerf::nerf::config::WarpCodes::Learned,
            WarpCodesArg::Time => vknerf::nerf::config::WarpCodes::Time,
        }
    }
}

/// `--watchdogs`: what the training watchdogs do when one fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum WatchdogArg {
    /// Stop with an error on a collapse (the non-finite watchdogs always stop).
    Stop,
    /// Warn and go on after a collapse.
    Warn,
    /// No watchdogs (the trainer still skips steps with non-finite gradients
    /// and never writes a non-finite checkpoint).
    Off,
}

/// `--perturb-poses DEG,PCT`.
fn parse_perturb(s: &str) -> Result<(f32, f32), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| {
        format!("'{s}': give DEG,PCT (rotation degrees, translation % of the camera distance)")
    })?;
    let num = |t: &str, what: &str| {
        t.trim()
            .parse::<f32>()
            .map_err(|e| format!("'{s}': {what} '{t}': {e}"))
    };
    Ok((num(a, "degrees")?, num(b, "percent")?))
}

/// `--exposure-spread LO,HI`.
fn parse_spread(s: &str) -> Result<(f32, f32), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("'{s}': give LO,HI (the exposure factors' range, e.g. 0.5,1.5)"))?;
    let num = |t: &str, what: &str| {
        t.trim()
            .parse::<f32>()
            .map_err(|e| format!("'{s}': {what} '{t}': {e}"))
    };
    Ok((num(a, "LO")?, num(b, "HI")?))
}

/// What `render` and `eval` take.
#[derive(clap::Args)]
struct ViewArgs {
    /// checkpoint.safetensors from `train`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The dataset (its cameras, and the ground truth for `eval`); `render
    /// --split orbit|train` works without it, from the checkpoint's scene and
    /// training cameras.
    #[arg(long)]
    data: Option<PathBuf>,
    /// A moving scene's instant: the index N of the training frame whose
    /// instant a deformable model (nerfies) renders (`render`: every view;
    /// `eval`: every view, instead of each view's own instant). Also takes
    /// `world` or `capture`, as --coords (the older spelling).
    #[arg(long)]
    frame: Option<FrameArg>,
    /// Coordinates of the camera path `render --split orbit` writes beside its
    /// frames: world (vknerf's normalised scene) or capture (the capture's own).
    #[arg(long)]
    coords: Option<ExportFrame>,
    /// test or val (and, for `render`, orbit or train).
    #[arg(long, default_value = "test")]
    split: String,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Average N x N pixel blocks when loading.
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// auto (fused kernel on GPUs, staged kernels on CPU devices), fused or staged.
    #[arg(long, default_value = "auto")]
    render_path: String,
    /// Use every N-th view of the split only.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// Mip-NeRF's multiscale protocol: every chosen view at full, 1/2, 1/4
    /// and 1/8 resolution (`eval`: PSNR and SSIM per scale and their average).
    #[arg(long)]
    multiscale: bool,
    #[command(flatten)]
    read: FormatArgs,
}

/// `--frame`: a training frame's index, or (the older meaning) the
/// coordinates of written camera paths.
#[derive(Debug, Clone, Copy)]
enum FrameArg {
    /// A training frame's index.
    Index(u32),
    /// `world` or `capture`.
    Coords(ExportFrame),
}

impl std::str::FromStr for FrameArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.parse::<u32>() {
            Ok(n) => Ok(FrameArg::Index(n)),
            Err(_) => s.parse::<ExportFrame>().map(FrameArg::Coords).map_err(|_| {
                format!(
                    "'{s}': --frame takes a training frame's index (0, 1, ...) or world / \
                     capture (the camera path's coordinates, as --coords)"
                )
            }),
        }
    }
}

impl ViewArgs {
    /// The camera path's coordinates (--coords, or --frame world|capture).
    fn coords(&self) -> ExportFrame {
        match (self.coords, self.frame) {
            (Some(c), _) => c,
            (None, Some(FrameArg::Coords(c))) => c,
            _ => ExportFrame::World,
        }
    }

    /// The training frame --frame names, if it names one.
    fn frame_index(&self) -> Option<u32> {
        match self.frame {
            Some(FrameArg::Index(n)) => Some(n),
            _ => None,
        }
    }

    /// The model of `checkpoint` over `dataset`, rendering by `render_path`.
    fn model<'c>(
        &self,
        ctx: &'c Context,
        dataset: &Dataset,
    ) -> vknerf::Result<Box<dyn Model + 'c>> {
        let m = model::model_from_checkpoint(ctx, dataset, &self.checkpoint)?;
        m.set_render_path(ctx, &self.render_path)?;
        Ok(m)
    }

    /// `--data`, or an error saying that this needs it.
    fn data(&self, what: &str) -> vknerf::Result<&PathBuf> {
        self.data.as_ref().ok_or_else(|| {
            vknerf::Error::Invalid(format!(
                "{what} needs --data (the checkpoint stores only the scene and its training \
                 cameras: render --split orbit or train works without it)"
            ))
        })
    }
}

/// How the viewer's server listens (`view`, `train --view`).
#[derive(clap::Args, Clone)]
struct ServeArgs {
    /// The viewer's TCP port (on 127.0.0.1 unless --bind-any).
    #[arg(long, default_value_t = vknerf::viewer::DEFAULT_PORT)]
    port: u16,
    /// Listen on every network interface (0.0.0.0), not only this machine's
    /// loopback: anyone who can reach the port sees the model and can pause
    /// training.
    #[arg(long)]
    bind_any: bool,
}

impl ServeArgs {
    /// Starts the viewer for `model`, printing where it listens.
    fn start(&self, model: &dyn Model, training: bool) -> vknerf::Result<vknerf::viewer::Viewer> {
        let options = vknerf::viewer::ViewerOptions {
            port: self.port,
            bind_any: self.bind_any,
            ..Default::default()
        };
        let scene = vknerf::viewer::SceneJson::of(model.scene(), &model.config().preset, training);
        let viewer = vknerf::viewer::Viewer::start(&options, &scene)?;
        if self.bind_any {
            println!(
                "viewer: listening on every interface ({}): other machines can reach it; open {}",
                viewer.addr(),
                viewer.url()
            );
        } else {
            println!(
                "viewer: open {} (this machine only; --bind-any for others)",
                viewer.url()
            );
        }
        Ok(viewer)
    }
}

/// What `render` takes besides [`ViewArgs`].
#[derive(clap::Args)]
struct RenderArgs {
    #[command(flatten)]
    view: ViewArgs,
    /// Render W pixels across: the cameras' intrinsics scaled, the height in
    /// proportion (e.g. --width 800 for an 800x800 orbit of a model trained
    /// at 200x200). Default: the cameras' own size (the checkpoint's training
    /// views, or --data's with --downscale).
    #[arg(long)]
    width: Option<u32>,
    /// Orbit: frames around the scene [default: 36].
    #[arg(long)]
    frames: Option<usize>,
    /// Orbit: frames per second of the video and of camera_path.json
    /// [default: 12].
    #[arg(long)]
    fps: Option<f64>,
    /// Orbit: auto (MP4 when ffmpeg is found, else GIF), mp4 (H.264), webm
    /// (VP9) or gif. MP4 and WebM run the system's ffmpeg (tools/setup.sh
    /// installs it; VKNERF_FFMPEG names another program) [default: auto].
    #[arg(long)]
    video: Option<VideoFormat>,
    /// A moving scene's instant as a time in [0, 1]: the training frame
    /// nearest it (instead of --frame N).
    #[arg(long, conflicts_with = "frame")]
    time: Option<f32>,
    /// --split timelapse: the training camera it is seen from [default: 0].
    #[arg(long)]
    camera: Option<usize>,
    /// A nerfstudio camera path (camera_path.json from the viewer's "Save
    /// camera path", or from a render): its frames at its render_width x
    /// render_height (--width rescales) and a video at its fps (--fps
    /// overrides), as camera_path_NNN.png and camera_path.mp4 / .gif.
    /// Coordinates as --coords (default world).
    #[arg(long, conflicts_with_all = ["frames", "time", "camera", "multiscale"])]
    camera_path: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: generate the built-in scene if absent, train about three
    /// minutes, evaluate on its test split, render an orbit.
    Demo {
        /// Where everything goes.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Training seconds.
        #[arg(long, default_value_t = 180.0)]
        seconds: f64,
    },
    /// Train a radiance field on a dataset (Blender, Instant-NGP, COLMAP or LLFF).
    Train {
        /// Dataset folder (or transforms.json, poses_bounds.npy).
        #[arg(long)]
        data: PathBuf,
        #[command(flatten)]
        read: FormatArgs,
        /// Output folder: checkpoint.safetensors, metrics.json.
        #[arg(long)]
        out: PathBuf,
        /// Train for this many seconds (of training: pauses and the
        /// viewer's renders are not counted)...
        #[arg(long, conflicts_with = "steps")]
        seconds: Option<f64>,
        /// ...or this many steps (default: 120 seconds).
        #[arg(long)]
        steps: Option<u32>,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        /// Model preset (`vknerf presets`).
        #[arg(long, default_value = "instant_ngp")]
        preset: String,
        /// The hash table: `auto` (the default of the hash-grid presets)
        /// sizes it from the training images (the pixels that see the scene)
        /// and a --seconds budget (the samples the run trains at the rate of
        /// a few probe steps; a --steps budget keeps the images'), within the device's
        /// memory (the rule is in the README); `preset` keeps the preset's
        /// own (Instant-NGP's 2^19; the default of `demo`, sized to the
        /// built-in scene); N fixes it at 2^N entries (10 to 24). Dense
        /// presets keep their size.
        #[arg(long)]
        size: Option<vknerf::config::TableSize>,
        /// Cap the model at N trainable parameters: the hash table is
        /// lowered until it fits (an error where a fixed --size does not).
        #[arg(long)]
        max_params: Option<u64>,
        /// Cap the model at M MiB of f32 parameters (M * 2^18 parameters).
        #[arg(long)]
        max_mb: Option<f64>,
        /// Samples per training batch.
        #[arg(long)]
        batch_samples: Option<u32>,
        /// Continue from out/checkpoint.safetensors.
        #[arg(long)]
        resume: bool,
        /// Write out/checkpoint.safetensors every this many seconds of
        /// training (and at the end).
        #[arg(long, default_value_t = 60.0)]
        checkpoint_every: f64,
        /// Append a row to out/train_log.csv (step, loss, samples/s, resident
        /// memory, device memory) every this many seconds (0: no log).
        #[arg(long, default_value_t = 10.0)]
        log_every: f64,
        /// Seed for initialisation and sampling.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Reproducible training: gradients summed in a fixed order (no float
        /// atomics), so two runs of the same --steps with the same --seed on
        /// the same device and driver write bit-identical checkpoints (a
        /// --seconds budget is not reproducible: the step count varies).
        /// Slower; hash-grid presets without --appearance only. Stored in the
        /// checkpoint (--resume keeps it).
        #[arg(long)]
        deterministic: bool,
        /// Score every N-th held-out view after training (0: none).
        #[arg(long, default_value_t = 1)]
        eval_every: usize,
        /// Dense presets: stratified (coarse) samples per ray.
        #[arg(long)]
        coarse_samples: Option<u32>,
        /// Dense presets: importance (fine) samples per ray; 0 trains the coarse network alone.
        #[arg(long)]
        fine_samples: Option<u32>,
        /// Dense presets: rays per training batch.
        #[arg(long)]
        rays_per_batch: Option<u32>,
        /// Unbounded scenes: contract space beyond the scene box before the
        /// hash grid (Mip-NeRF 360; default true), or spread the grid over
        /// every cascade (Instant-NGP's aabb_scale; false).
        #[arg(long)]
        contraction: Option<bool>,
        /// Weight of Mip-NeRF 360's distortion loss (against floaters and
        /// haze; default: the preset's, which depends on the scene kind).
        #[arg(long)]
        distortion: Option<f32>,
        /// Hash-grid presets: steps grow as `t * CONE_ANGLE` (at least the
        /// scene box's diagonal / 1024, at most an outer cell), 0 for
        /// constant steps (default: the preset's for the scene; on unbounded
        /// scenes about 5 pixel footprints a step, 1/256 to 1/64).
        #[arg(long)]
        cone_angle: Option<f32>,
        /// Rays start this far from their camera, in the scene's units
        /// (Instant-NGP's `near_distance`; the data line prints the cameras'
        /// distance). Default: on unbounded scenes 0.8 of the nearest depth
        /// bound (COLMAP's sparse points, LLFF's bounds), else 0.
        #[arg(long)]
        near: Option<f32>,
        /// Per-image appearance codes of N dims (a multiple of 4 up to 32;
        /// NeRF-W / nerfacto, for captures whose exposure or white balance
        /// changes between photos), 0 for none. Stored in the checkpoint
        /// (`render` and `eval` use the mean code); `--resume` keeps the
        /// checkpoint's.
        #[arg(long, default_value_t = 0)]
        appearance: u32,
        /// Mip-NeRF's multiscale protocol: train (and score the held-out
        /// views) on every image at full, 1/2, 1/4 and 1/8 resolution
        /// (box-filtered in premultiplied alpha; each scale gets a quarter
        /// of the rays, which weights each pixel by its area as Mip-NeRF
        /// does).
        #[arg(long)]
        multiscale: bool,
        /// nerfies: the warp field, se3 (Nerfies) or translation (its
        /// ablation) [default: se3].
        #[arg(long)]
        warp: Option<WarpArg>,
        /// nerfies: each frame's warp code, learned (Nerfies) or a fixed
        /// encoding of its capture time (needs every frame's time)
        /// [default: learned].
        #[arg(long)]
        warp_codes: Option<WarpCodesArg>,
        /// nerfies: weight of the elastic regulariser (0: off; the loss is
        /// weight c^2 rho, Nerfies' 1e-3 c rho being 1e-3 / 0.03) [default: 0.0333].
        #[arg(long)]
        elastic: Option<f32>,
        /// nerfies: weight of the background regulariser (0: off; it needs
        /// the dataset's static points; Nerfies' 1 c rho being 1 / 0.03) [default: 33.3].
        #[arg(long)]
        background_loss: Option<f32>,
        /// nerfies: steps over which the deformation's encoding window opens
        /// (coarse-to-fine; 0: the whole encoding from the start) [default: 200].
        #[arg(long)]
        warp_window_steps: Option<u32>,
        /// nerfies: Adam's learning rate of the deformation network and the
        /// warp codes [default: 0.001, Nerfies'].
        #[arg(long)]
        warp_lr: Option<f32>,
        /// Noise on the training cameras (a stability study, as BARF's):
        /// each one turned by exactly DEG degrees about a random axis and
        /// moved by PCT% of its distance to the scene centre in a random
        /// direction, drawn from --seed (docs/watchdogs.md).
        #[arg(long, value_name = "DEG,PCT", value_parser = parse_perturb)]
        perturb_poses: Option<(f32, f32)>,
        /// Refine the training cameras' poses with the field (nerfstudio's
        /// camera optimiser, BARF's coarse-to-fine hash levels; see
        /// docs/pose_refinement.md): writes out/refined_transforms.json, and
        /// eval and render align their cameras to the refined ones.
        #[arg(long)]
        refine_poses: bool,
        /// With --refine-poses: the steps over which the hash levels open
        /// coarse-to-fine (BARF's window; 0,0: none) [default: 10,100].
        #[arg(long, value_name = "START,END")]
        pose_window: Option<String>,
        /// With --refine-poses: Adam's learning rate of the pose corrections
        /// at the first step; it decays exponentially to a hundredth of it
        /// [default: 0.001, BARF's].
        #[arg(long, value_name = "LR")]
        pose_lr: Option<f32>,
        /// Train on N of the split's views, evenly spread over its order
        /// (the offset drawn from --seed).
        #[arg(long, value_name = "N")]
        train_views: Option<usize>,
        /// Gaussian noise of standard deviation SIGMA (a fraction of the full
        /// range) on every colour value of the training images, clamped to
        /// [0, 1], drawn from --seed (docs/stability.md).
        #[arg(long, value_name = "SIGMA")]
        image_noise: Option<f32>,
        /// Each training image's colour scaled by its own factor, drawn
        /// log-uniformly in [LO, HI] from --seed (an exposure change between
        /// photos; docs/stability.md).
        #[arg(long, value_name = "LO,HI", value_parser = parse_spread)]
        exposure_spread: Option<(f32, f32)>,
        /// Spherical-harmonics bands of the view direction, 1 to 4 (SH
        /// presets; default: the preset's, 4).
        #[arg(long, value_name = "N")]
        sh_degree: Option<u32>,
        /// Drop the view direction: SH of one band, the constant Y_0^0, so
        /// the colour network's direction input is the same for every
        /// direction (SH presets; the same as --sh-degree 1).
        #[arg(long, conflicts_with = "sh_degree")]
        no_view_dirs: bool,
        /// Adam's learning rate of the field [default: the preset's].
        #[arg(long)]
        lr: Option<f32>,
        /// The training watchdogs (colour and density collapse, a rising or
        /// non-finite loss, non-finite gradients and parameters): stop on a
        /// failure, warn and go on, or off.
        #[arg(long, value_enum, default_value_t = WatchdogArg::Stop)]
        watchdogs: WatchdogArg,
        /// Serve the browser viewer while training: watch the scene appear,
        /// the loss and PSNR live; pause, resume, save a checkpoint. Renders
        /// take at most a quarter of the wall time; neither they nor pauses
        /// spend --seconds (docs/viewer.md).
        #[arg(long)]
        view: bool,
        #[command(flatten)]
        serve: ServeArgs,
    },
    /// Fly through a trained model in a browser: serves the viewer's page
    /// (progressive renders, training cameras, depth, PNG and camera-path
    /// export) until interrupted.
    View {
        /// checkpoint.safetensors from `train`.
        #[arg(long)]
        checkpoint: PathBuf,
        /// The dataset (for its cameras); without it, the checkpoint's scene
        /// and training cameras.
        #[arg(long)]
        data: Option<PathBuf>,
        #[command(flatten)]
        read: FormatArgs,
        /// auto (fused kernel on GPUs, staged kernels on CPU devices), fused or staged.
        #[arg(long, default_value = "auto")]
        render_path: String,
        /// Stop serving after this many seconds (default: until interrupted).
        #[arg(long)]
        seconds: Option<f64>,
        #[command(flatten)]
        serve: ServeArgs,
    },
    /// Render a split (PNG, depth EXR and preview per view) or an orbit (those
    /// per frame, and an MP4, WebM or GIF video).
    Render(RenderArgs),
    /// Evaluate a checkpoint on a split: PSNR and SSIM per view and mean, in metrics.json.
    Eval(ViewArgs),
    /// List the model presets (`--json`: each one's full configuration).
    Presets {
        /// Print each preset's configuration as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Every kernel against its CPU oracle on the selected device (reduced sizes).
    Check {
        /// Where to write the results.
        #[arg(long, default_value = "out/check")]
        out: PathBuf,
    },
    /// Render the built-in procedural scene into a posed dataset (Blender
    /// format: transforms_{train,val,test}.json, RGBA PNGs, exact depth as EXR;
    /// or a COLMAP model or LLFF poses_bounds.npy beside images/; with
    /// --motion, a moving scene, also in Nerfies' format).
    Generate {
        /// object (the objects alone, cameras all around), forward (a
        /// forward-facing rig in a room, as LLFF captures) or unbounded (a
        /// 360-degree walk, ground and sky all around).
        #[arg(long, default_value = "object")]
        layout: vknerf::data::SceneKind,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// blender, colmap-text, colmap-bin, llff or nerfies (nerfies needs
        /// --motion).
        #[arg(long, default_value = "blender")]
        format: vknerf::scene::SceneFormat,
        /// The moving scene: a box that slides and turns, a torus
        /// that breathes, a monocular orbiting train camera and a validation
        /// rig 35 degrees beside it at the same instants (test: every 4th
        /// instant); frames carry their time, static background points
        /// are written. Amplitude 1 unless --motion-amplitude says.
        #[arg(long)]
        motion: bool,
        /// How far the moving scene moves (implies --motion): 0 (the static
        /// scene written as a moving one, the control) to 2; 1 moves the box
        /// by 0.25 units and 40 degrees.
        #[arg(long)]
        motion_amplitude: Option<f32>,
        /// COLMAP: one camera shared by every image (default: one per image).
        #[arg(long)]
        shared_camera: bool,
        /// Training views (validation and test get a quarter each).
        #[arg(long, default_value_t = vknerf::scene::generator::GenerateOptions::default().views)]
        views: usize,
        /// Image side in pixels.
        #[arg(long, default_value_t = vknerf::scene::generator::GenerateOptions::default().size)]
        size: u32,
        /// Random seed for the cameras.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Shiny materials: every surface's highlight raised (the stability
        /// study's specular scene; docs/stability.md). Same geometry and depth.
        #[arg(long)]
        specular: bool,
    },
    /// Geometry out of a trained field: `depth` (EXR + preview per view into
    /// the folder --out), `points` (PLY point cloud) or `mesh` (PLY or OBJ by
    /// the extension of each --out); or `checkpoint`: the model for
    /// distribution (parameters, configuration, scene and cameras, without
    /// the optimiser's state; `--half` stores the parameters as F16) into
    /// the file --out, which render, eval, export and view read.
    Export {
        /// depth, points, mesh or checkpoint.
        what: String,
        /// checkpoint: store the parameters in half precision (F16; the
        /// occupancy grid stays F32).
        #[arg(long)]
        half: bool,
        /// checkpoint.safetensors from `train`.
        #[arg(long)]
        checkpoint: PathBuf,
        /// The dataset (for its cameras); without it, the checkpoint's scene
        /// and training cameras.
        #[arg(long)]
        data: Option<PathBuf>,
        #[command(flatten)]
        read: FormatArgs,
        /// Coordinates of points, meshes and depth: world (vknerf's normalised
        /// scene) or capture (the COLMAP / LLFF capture's own).
        #[arg(long, default_value = "world")]
        frame: ExportFrame,
        /// Output: a folder (depth), a .ply (points), .ply and/or .obj (mesh; repeat --out).
        #[arg(long, required = true)]
        out: Vec<PathBuf>,
        /// The split whose cameras are used.
        #[arg(long, default_value = "train")]
        split: String,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        /// Frames to use, comma-separated (default: all of the split).
        #[arg(long, value_delimiter = ',')]
        views: Option<Vec<usize>>,
        /// Use every N-th frame only.
        #[arg(long, default_value_t = 1)]
        every: usize,
        /// Depth to back-project: median or expected.
        #[arg(long, default_value = "median")]
        depth: String,
        /// Pixels below this opacity are background.
        #[arg(long, default_value_t = 0.95)]
        min_opacity: f32,
        /// Thin the cloud to one point per voxel of this side (scene units; 0: off).
        #[arg(long, default_value_t = 0.0)]
        voxel: f32,
        /// Neighbours of the statistical outlier filter (0: off).
        #[arg(long, default_value_t = 16)]
        knn: usize,
        /// Drop points whose mean neighbour distance exceeds mean + this * std.
        #[arg(long, default_value_t = 2.0)]
        std_ratio: f32,
        /// Mesh: lattice points along the box's longest side.
        #[arg(long, default_value_t = 128)]
        resolution: u32,
        /// Mesh: isosurface density (sigma per scene unit).
        #[arg(long, default_value_t = vknerf::geometry::DEFAULT_DENSITY_THRESHOLD)]
        threshold: f32,
        /// Write PLY as ASCII (default binary little-endian).
        #[arg(long)]
        ascii: bool,
        /// Mesh: also rasterize it from the first selected view into this PNG.
        #[arg(long)]
        preview: Option<PathBuf>,
        /// Width of the --preview image in pixels.
        #[arg(long, default_value_t = 320)]
        preview_width: u32,
    },
    /// Geometric accuracy on the built-in generated scene (`vknerf generate`
    /// or `vknerf demo`): held-out depth errors, Chamfer and F-score of the
    /// point cloud and the mesh; writes points.ply, mesh.ply, mesh.obj,
    /// mesh.png and metrics.json into --out.
    GeometryEval {
        /// checkpoint.safetensors from `train`.
        #[arg(long)]
        checkpoint: PathBuf,
        /// The generated dataset (with its exact depth files).
        #[arg(long)]
        data: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Back-project every N-th training frame.
        #[arg(long, default_value_t = 1)]
        every: usize,
        /// Mesh: lattice points along the box's longest side.
        #[arg(long, default_value_t = 128)]
        resolution: u32,
        /// Mesh: isosurface density (sigma per scene unit).
        #[arg(long, default_value_t = vknerf::geometry::DEFAULT_DENSITY_THRESHOLD)]
        threshold: f32,
        /// F-score threshold as a share of the true surfaces' box diagonal.
        #[arg(long, default_value_t = 0.01)]
        tau: f64,
    },
    /// Write a dataset (COLMAP, LLFF, Blender, Instant-NGP) as one
    /// nerfstudio-style transforms.json in vknerf's normalised world: every
    /// frame of every split, pointing at the original images.
    Import {
        /// The dataset folder.
        #[arg(long)]
        data: PathBuf,
        /// Output folder (gets transforms.json).
        #[arg(long)]
        out: PathBuf,
        /// Point at DATA/images_N copies (they must exist).
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        #[command(flatten)]
        read: FormatArgs,
    },
    /// Fit one image (pixel -> RGB) with relu, pe, fourier, siren or hash; PSNR per step.
    FitImage(vknerf::fit_image::FitImageArgs),
    /// Print the chosen device and its limits.
    Info,
    /// List the Vulkan devices vknerf can use, best first.
    Devices,
}

fn open(cli: &Cli) -> vknerf::Result<Context> {
    cli.device.open()
}

fn run(cli: &Cli) -> vknerf::Result<bool> {
    match &cli.command {
        Command::Devices => {
            for info in Context::list_devices()? {
                println!("{info}");
            }
            Ok(true)
        }
        Command::Generate {
            layout,
            out,
            format,
            shared_camera,
            motion,
            motion_amplitude,
            views,
            size,
            seed,
            specular,
        } => {
            let opts = vknerf::scene::generator::GenerateOptions {
                views: *views,
                size: *size,
                seed: *seed,
                motion: motion_amplitude.or(motion.then_some(1.0)),
                specular: *specular,
            };
            let start = std::time::Instant::now();
            let how = vknerf::scene::GeneratedFormat {
                shared_camera: *shared_camera,
                layout: *layout,
                ..vknerf::scene::GeneratedFormat::new(*format)
            };
            let g = vknerf::scene::generate_as(out, &opts, &how)?;
            println!(
                "wrote {} ({} layout, {}: {} train, {} val, {} test views at {}x{} px, depth EXR under depth/) in {:.1} s",
                g.dir.display(),
                g.kind,
                format.name(),
                g.train,
                g.val,
                g.test,
                g.size,
                g.size,
                start.elapsed().as_secs_f64()
            );
            if let Some(a) = g.motion {
                println!(
                    "moving scene, amplitude {a}: the box slides and turns, the torus breathes; \
                     test = the validation rig at every 4th instant; {} static background points",
                    g.background_points.len()
                );
            }
            if !matches!(
                format,
                vknerf::scene::SceneFormat::Blender | vknerf::scene::SceneFormat::Nerfies
            ) {
                println!(
                    "an object on a transparent background, seen from all around: train it with \
                     --scene object (vknerf would take a capture like this for an unbounded scene)"
                );
            }
            Ok(true)
        }
        Command::Presets { json } => {
            for (name, about) in ModelConfig::describe_presets() {
                if *json {
                    let cfg = ModelConfig::preset(name)?;
                    println!(
                        "{name}: {}",
                        serde_json::to_string(&cfg).expect("plain data")
                    );
                } else {
                    println!("{name:<16} {about}");
                }
            }
            Ok(true)
        }
        Command::Train {
            data,
            read,
            out,
            seconds,
            steps,
            downscale,
            preset,
            size,
            max_params,
            max_mb,
            batch_samples,
            resume,
            checkpoint_every,
            log_every,
            seed,
            deterministic,
            eval_every,
            coarse_samples,
            fine_samples,
            rays_per_batch,
            contraction,
            distortion,
            cone_angle,
            near,
            appearance,
            multiscale,
            warp,
            warp_codes,
            elastic,
            background_loss,
            warp_window_steps,
            warp_lr,
            perturb_poses,
            train_views,
            image_noise,
            exposure_spread,
            sh_degree,
            no_view_dirs,
            lr,
            watchdogs,
            view,
            serve,
            refine_poses,
            pose_window,
            pose_lr,
        } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info().name);
            let opts = read.options(*downscale);
            let mut base = load(data, Split::Train, &opts)?;
            if let Some(n) = train_views {
                let kept = vknerf::data::subset_views(&mut base, *n, *seed)?;
                println!("training on {n} views: {kept:?}");
            }
            if *refine_poses && *multiscale {
                return Err(vknerf::Error::Invalid(
                    "--refine-poses does not combine with --multiscale: the scales of one \
                     photo would each get a pose correction of their own; train at one scale"
                        .into(),
                ));
            }
            // The unperturbed training cameras, the truth the given and the
            // refined poses are scored against (one scale only).
            let mut truth = None;
            if let Some((deg, pct)) = perturb_poses {
                if !*multiscale {
                    truth = Some(base.frames.iter().map(|f| f.camera).collect::<Vec<_>>());
                }
                vknerf::data::perturb_poses(&mut base, *deg, *pct, *seed)?;
                println!(
                    "training cameras perturbed: {deg} degrees about a random axis, {pct}% of \
                     the camera distance in a random direction (seed {seed})"
                );
            }
            if let Some(sigma) = image_noise {
                vknerf::data::add_image_noise(&mut base, *sigma, *seed)?;
                println!("training images: Gaussian noise of sigma {sigma} (seed {seed})");
            }
            let mut exposures = None;
            if let Some((lo, hi)) = exposure_spread {
                let f = vknerf::data::spread_exposures(&mut base, *lo, *hi, *seed)?;
                println!(
                    "training images: exposures scaled by factors log-uniform in [{lo}, {hi}] \
                     (seed {seed})"
                );
                exposures = Some(f);
            }
            let train = with_scales(base, *multiscale)?;
            let mut cfg = ModelConfig::preset_for_with(preset, &train, *contraction)?;
            if *no_view_dirs {
                cfg = cfg.with_sh_degree(1)?;
            } else if let Some(d) = sh_degree {
                cfg = cfg.with_sh_degree(*d)?;
            }
            if let Some(r) = lr {
                if !(r.is_finite() && *r > 0.0) {
                    return Err(vknerf::Error::Invalid(format!(
                        "--lr must be a positive number, not {r}"
                    )));
                }
                cfg.optimizer.learning_rate = *r;
            }
            if let Some(d) = distortion {
                cfg.sampling.distortion = *d;
            }
            if let Some(c) = cone_angle {
                if !(c.is_finite() && (0.0..=1.0).contains(c)) {
                    return Err(vknerf::Error::Invalid(format!(
                        "--cone-angle must be a number from 0 to 1, not {c}"
                    )));
                }
                cfg.sampling.cone_angle = *c;
            }
            if let Some(n) = near {
                if !(n.is_finite() && *n >= 0.0) {
                    return Err(vknerf::Error::Invalid(format!(
                        "--near must be a distance of 0 or more, not {n}"
                    )));
                }
                cfg.sampling.near = *n;
            }
            match batch_samples {
                Some(b) => cfg.batch_samples = *b,
                None => {
                    let before = cfg.batch_samples;
                    cfg = cfg.for_device(ctx.info());
                    if let Some(note) = cfg.batch_fit_note(before, ctx.info()) {
                        println!("{note}");
                    } else if cfg.batch_samples != before {
                        println!(
                            "batch: {} samples, the default on CPU devices (a CPU's step time \
                             grows with the batch: more, smaller steps train faster in a time \
                             budget; --batch-samples sets it)",
                            cfg.batch_samples
                        );
                    }
                }
            }
            let dense_flags = [coarse_samples, fine_samples, rays_per_batch];
            match cfg.dense.as_mut() {
                Some(d) => {
                    d.coarse_samples = coarse_samples.unwrap_or(d.coarse_samples);
                    d.fine_samples = fine_samples.unwrap_or(d.fine_samples);
                    d.rays_per_batch = rays_per_batch.unwrap_or(d.rays_per_batch);
                    cfg.batch_samples = d.rays_per_batch * d.fine_samples_per_ray();
                }
                None if dense_flags.iter().any(|f| f.is_some()) => {
                    return Err(vknerf::Error::Invalid(format!(
                        "--coarse-samples, --fine-samples and --rays-per-batch apply to the dense \
                         presets (nerf, mip_nerf, siren, fourier), not to '{preset}'"
                    )));
                }
                None => {}
            }
            if *appearance > 0 {
                cfg = cfg.with_appearance(*appearance, train.frames.len() as u32);
            }
            match cfg.deformation.as_mut() {
                Some(d) => {
                    if let Some(w) = warp {
                        *d = d.with_mode(w.mode());
                    }
                    if let Some(c) = warp_codes {
                        d.codes = c.codes();
                    }
                    d.elastic_weight = elastic.unwrap_or(d.elastic_weight);
                    d.background_weight = background_loss.unwrap_or(d.background_weight);
                    d.alpha_steps = warp_window_steps.unwrap_or(d.alpha_steps);
                    d.learning_rate = warp_lr.unwrap_or(d.learning_rate);
                    if d.background_weight > 0.0 && train.background_points.is_empty() {
                        println!(
                            "deformation: the dataset has no static points (Nerfies' points.npy), \
                             so the background regulariser is off"
                        );
                    }
                }
                None if warp.is_some()
                    || warp_codes.is_some()
                    || warp_lr.is_some()
                    || elastic.is_some()
                    || background_loss.is_some()
                    || warp_window_steps.is_some() =>
                {
                    return Err(vknerf::Error::Invalid(format!(
                        "--warp, --warp-codes, --warp-lr, --elastic, --background-loss and --warp-window-steps apply to \
                         the deformable preset (nerfies), not to '{preset}'"
                    )));
                }
                None => {}
            }
            cfg.deterministic = *deterministic;
            let request = vknerf::config::SizeRequest {
                table: *size,
                max_params: vknerf::config::SizeRequest::cap(*max_params, *max_mb)?,
                ..Default::default()
            };
            if *resume && (size.is_some() || request.max_params.is_some()) {
                return Err(vknerf::Error::Invalid(
                    "--size, --max-params and --max-mb size a new model; --resume keeps the \
                     checkpoint's (start a new run in another --out to change it)"
                        .into(),
                ));
            }
            if *refine_poses {
                let mut p = PoseRefineConfig::new(train.frames.len() as u32);
                if let Some(w) = pose_window {
                    p.coarse_to_fine = poses::parse_window(w)?;
                }
                if let Some(lr) = pose_lr {
                    p.final_learning_rate = lr / 100.0;
                    p.learning_rate = *lr;
                }
                cfg.pose_refinement = Some(p);
            } else if pose_window.is_some() || pose_lr.is_some() {
                return Err(vknerf::Error::Invalid(
                    "--pose-window and --pose-lr apply with --refine-poses".into(),
                ));
            }
            let ckpt = out.join("checkpoint.safetensors");
            // A resumed run continues the budget: --steps N counts the
            // checkpoint's steps, --seconds S its training seconds.
            let mut prior_seconds = 0.0;
            // The budget left after `done` steps and `prior` seconds.
            let budget_after = |done: u32, prior: f64| match (seconds, steps) {
                (_, Some(n)) => Budget::Steps(n.saturating_sub(done)),
                (Some(s), None) => Budget::Seconds((s - prior).max(0.0)),
                (None, None) => Budget::Seconds((DEFAULT_TRAIN_SECONDS - prior).max(0.0)),
            };
            let mut sizing = None;
            let mut trainer = if *resume {
                let (model, ck, from) = model::resume_from_checkpoint(&ctx, &train, &ckpt, preset)?;
                prior_seconds = run::checkpoint_train_seconds(&ck);
                println!(
                    "resuming from {} at step {} ({:.1} s trained)",
                    from.display(),
                    ck.step,
                    prior_seconds
                );
                model
            } else {
                // `--size auto` reads the budget: a time budget's rate is
                // measured by a few probe steps, off the clock.
                let (model, sized) = run::new_sized_model(
                    &ctx,
                    &train,
                    &cfg,
                    &request,
                    budget_after(0, 0.0),
                    *seed,
                )?;
                sizing = Some(sized);
                model
            };
            if *deterministic && !trainer.config().deterministic {
                return Err(vknerf::Error::Invalid(format!(
                    "--deterministic: {} was trained without it, and --resume keeps the \
                     checkpoint's setting; drop --deterministic or start a new run",
                    ckpt.display()
                )));
            }
            println!("model {}", trainer.config().summary());
            if let Some(sizing) = &sizing {
                println!("{}", sizing.summary());
            }
            if let Some(sizes) = trainer.sizes_summary() {
                println!("sizes {sizes} (--batch-samples changes the batch)");
            }
            let done = trainer.step_count();
            let budget = budget_after(done, prior_seconds);
            if checkpoint_every.is_nan() || *checkpoint_every <= 0.0 {
                return Err(vknerf::Error::Invalid(format!(
                    "--checkpoint-every must be a positive number of seconds, not {checkpoint_every}"
                )));
            }
            std::fs::create_dir_all(out).map_err(|source| vknerf::Error::Io {
                path: out.clone(),
                source,
            })?;
            let mut log = match *log_every {
                e if e > 0.0 => Some(TrainLog::open(&ctx, &out.join("train_log.csv"), e)?),
                _ => None,
            };
            let mut viewer = match view {
                true => Some(serve.start(trainer.as_ref(), true)?),
                false => None,
            };
            let mut watcher = viewer
                .as_mut()
                .map(|v| vknerf::viewer::TrainViewer::new(v, ckpt.clone()));
            let mut watch = (*watchdogs != WatchdogArg::Off).then(|| {
                Watchdogs::new(
                    &train,
                    WatchdogConfig {
                        stop_on_collapse: *watchdogs == WatchdogArg::Stop,
                        ..WatchdogConfig::default()
                    },
                )
            });
            let result = {
                let mut observers: Vec<&mut dyn TrainObserver> = Vec::new();
                if let Some(l) = log.as_mut() {
                    observers.push(l);
                }
                if let Some(w) = watch.as_mut() {
                    observers.push(w);
                }
                if let Some(w) = watcher.as_mut() {
                    observers.push(w);
                }
                run::train_resumed(
                    trainer.as_mut(),
                    budget,
                    prior_seconds,
                    out,
                    *checkpoint_every,
                    true,
                    &mut observers,
                )
            };
            let stability = serde_json::json!({
                "watchdogs": watch.as_ref().map(Watchdogs::to_json),
                "perturb_poses": perturb_poses.map(|(d, p)| serde_json::json!({"degrees": d, "percent": p})),
                "train_views": train_views,
                "image_noise": image_noise,
                "exposure_spread": exposure_spread.map(|(lo, hi)| serde_json::json!({
                    "lo": lo, "hi": hi, "distribution": "log-uniform", "factors": exposures,
                })),
                "sh_degree": trainer.config().dir_encoding.degree,
                "no_view_dirs": no_view_dirs,
                "parameters": trainer.parameter_count(),
                "sizing": &sizing,
            });
            let report = match result {
                Ok(r) => r,
                Err(e) => {
                    // The run failed (a watchdog, a refused checkpoint):
                    // metrics.json still says what was watched and why.
                    eprintln!();
                    let mut m = run::metrics_json(&ctx, None, None);
                    merge(&mut m, &stability);
                    m["error"] = serde_json::Value::String(e.to_string());
                    write_metrics(out, &m)?;
                    return Err(e);
                }
            };
            print_stages(&report);
            if let Some(w) = &watcher {
                println!(
                    "viewer: {:.1} s of renders, {:.1} s paused (neither counted as training \
                     time); the viewer stops now (vknerf view --checkpoint {} serves the trained \
                     model)",
                    w.render_seconds(),
                    w.paused_seconds(),
                    report.checkpoint.display()
                );
            }
            drop(watcher);
            drop(viewer);
            println!(
                "{} steps in {:.1} s (after {:.1} s compiling kernels), {:.0} samples/s; checkpoint {}",
                report.steps,
                report.train_seconds,
                report.compile_seconds,
                report.samples_per_second,
                report.checkpoint.display()
            );
            print_validation(&ctx);
            vknerf::io::fault_pause(vknerf::io::FAULT_PAUSE_BEFORE_EVAL_ENV);
            let summary = match *eval_every {
                0 => None,
                every => held_out(data, &opts)
                    .map(|mut d| {
                        d.frames = d.frames.into_iter().step_by(every).collect();
                        let d = with_scales(d, *multiscale)?;
                        run::evaluate(trainer.as_ref(), &d, None)
                    })
                    .transpose()?,
            };
            if let Some(s) = &summary {
                print_scales(s);
                println!(
                    "held-out PSNR {:.2} dB, SSIM {:.4}{}",
                    s.mean_psnr,
                    s.mean_ssim,
                    if s.per_scale.is_empty() {
                        ""
                    } else {
                        " (average over scales)"
                    }
                );
            }
            let mut m = run::metrics_json(&ctx, Some(&report), summary.as_ref());
            merge(&mut m, &stability);
            if let Some(p) = poses::report(trainer.as_ref(), &train, truth.as_deref(), out)? {
                m["pose_refinement"] = p;
            }
            write_metrics(out, &m)?;
            Ok(true)
        }
        Command::Render(render) => {
            if let Some(path) = &render.camera_path {
                return render_camera_path(cli, render, path);
            }
            let args = &render.view;
            let ViewArgs {
                split,
                out,
                downscale,
                ..
            } = args;
            let orbit = split == "orbit";
            let timelapse = split == "timelapse";
            let video_split = orbit || timelapse;
            if !video_split
                && (render.frames.is_some() || render.fps.is_some() || render.video.is_some())
            {
                return Err(vknerf::Error::Invalid(format!(
                    "--frames, --fps and --video apply to --split orbit or timelapse, not {split}"
                )));
            }
            if !timelapse && render.camera.is_some() {
                return Err(vknerf::Error::Invalid(
                    "--camera applies to --split timelapse".into(),
                ));
            }
            if render.width == Some(0) {
                return Err(vknerf::Error::Invalid(
                    "--width must be at least 1 pixel".into(),
                ));
            }
            if let Some(t) = render.time {
                if !(0.0..=1.0).contains(&t) {
                    return Err(vknerf::Error::Invalid(format!(
                        "--time is {t}; a capture's times run from 0 to 1"
                    )));
                }
            }
            let frames = render.frames.unwrap_or(36);
            let fps = render.fps.unwrap_or(12.0);
            if video_split && frames == 0 {
                return Err(vknerf::Error::Invalid("--frames must be at least 1".into()));
            }
            if !(fps.is_finite() && fps > 0.0) {
                return Err(vknerf::Error::Invalid(format!(
                    "--fps must be positive, got {fps}"
                )));
            }
            // The video's format first: asking for MP4 without ffmpeg fails
            // before anything renders.
            let video = if video_split {
                let choice = render
                    .video
                    .unwrap_or_default()
                    .choose(&Ffmpeg::from_env())?;
                println!("{choice}");
                Some(choice)
            } else {
                None
            };
            if args.multiscale && (video_split || args.data.is_none()) {
                return Err(vknerf::Error::Invalid(
                    "render --multiscale renders a dataset split's views at every scale: give \
                     --data and --split test, val or train"
                        .into(),
                ));
            }
            let ctx = open(cli)?;
            let opts = args.read.options(*downscale);
            // The model and the cameras: from the dataset's split, or, with
            // no --data, from the checkpoint (orbit, time-lapse or its
            // training cameras). `own`: each view's own instant, where the
            // views are of the capture (a moving scene's views).
            let (trainer, cameras, own, background) = match (&args.data, split.as_str()) {
                (Some(data), "orbit" | "timelapse") => {
                    let d = load(data, Split::Train, &opts)?;
                    let m = args.model(&ctx, &d)?;
                    (m, run::orbit_cameras(&d, frames)?, None, d.background)
                }
                (Some(data), other) => {
                    let d = with_scales(load_named(data, other, &opts)?, args.multiscale)?;
                    let m = args.model(&ctx, &d)?;
                    let own = d
                        .frames
                        .iter()
                        .map(|f| m.frame_of(f))
                        .collect::<vknerf::Result<Vec<_>>>()?;
                    (
                        m,
                        d.frames.iter().map(|f| f.camera).collect(),
                        Some(own),
                        d.background,
                    )
                }
                (None, "orbit" | "train" | "timelapse") => {
                    let ck = Checkpoint::load_or_previous(&args.checkpoint)?.0;
                    let m = model::model_for_rendering(&ctx, &ck)?;
                    m.set_render_path(&ctx, &args.render_path)?;
                    let scene = m.scene();
                    let (cameras, own) = match split.as_str() {
                        "train" => {
                            let cams = scene.cameras();
                            let own = (0..cams.len() as u32).map(Some).collect();
                            (cams, Some(own))
                        }
                        _ => (scene.video_path(frames)?, None),
                    };
                    let bg = scene.background;
                    (m, cameras, own, bg)
                }
                (None, other) => {
                    return Err(vknerf::Error::Invalid(format!(
                        "render --split {other} needs --data (the checkpoint stores only the \
                         scene and its training cameras: --split orbit, timelapse or train \
                         works without it)"
                    )))
                }
            };
            let deformable = trainer.config().deformation.is_some();
            let scene = trainer.scene();
            let chosen = match (args.frame_index(), render.time) {
                (Some(n), _) => Some(n),
                (None, Some(t)) => Some(scene.training_frame_at(t).ok_or_else(|| {
                    vknerf::Error::Invalid(
                        "--time: the model's scene is static (its training views have no times)"
                            .into(),
                    )
                })?),
                (None, None) => None,
            };
            if chosen.is_some() && !deformable {
                println!(
                    "note: '{}' is a static model; it renders the same scene at every frame",
                    trainer.config().preset
                );
            }
            let n_train = scene.cameras.len();
            let (cameras, at): (Vec<_>, Vec<Option<u32>>) = if timelapse {
                let k = render.camera.unwrap_or(0);
                let cams = scene.cameras();
                let cam = *cams.get(k).ok_or_else(|| {
                    vknerf::Error::Invalid(format!(
                        "--camera {k}: the model has {} training cameras",
                        cams.len()
                    ))
                })?;
                // Every training instant in time order, or `--frames` of
                // them evenly spread.
                let mut order: Vec<u32> = (0..n_train as u32).collect();
                if scene.times.len() == n_train {
                    order.sort_by(|a, b| {
                        scene.times[*a as usize].total_cmp(&scene.times[*b as usize])
                    });
                }
                let count = render.frames.unwrap_or(n_train).min(n_train).max(1);
                let picked: Vec<Option<u32>> = (0..count)
                    .map(|i| Some(order[i * n_train / count]))
                    .collect();
                (vec![cam; picked.len()], picked)
            } else {
                let at = match (chosen, own) {
                    (Some(n), _) => vec![Some(n); cameras.len()],
                    (None, Some(own)) => own,
                    // An orbit of a moving scene: its first frame's instant.
                    (None, None) if deformable => {
                        println!("rendering training frame 0's instant (--frame N or --time T for another)");
                        vec![Some(0); cameras.len()]
                    }
                    (None, None) => vec![None; cameras.len()],
                };
                (cameras, at)
            };
            if let Some(bad) = at
                .iter()
                .flatten()
                .find(|&&k| deformable && k as usize >= n_train)
            {
                return Err(vknerf::Error::Invalid(format!(
                    "--frame {bad}: the model has {n_train} training frames (0 to {})",
                    n_train.saturating_sub(1)
                )));
            }
            let mut cameras = cameras;
            if let Some(w) = render.width {
                for c in &mut cameras {
                    c.intrinsics = c.intrinsics.scaled_to_width(w);
                }
            }
            if let Some(video) = &video {
                let stem = if timelapse { "timelapse" } else { "orbit" };
                let report = run::render_video_at(
                    trainer.as_ref(),
                    stem,
                    &cameras,
                    &at,
                    background,
                    out,
                    video,
                    fps,
                )?;
                let scene = trainer.scene();
                let path: Vec<vknerf::data::Camera> = cameras
                    .iter()
                    .map(|c| scene.camera_to(c, args.coords()))
                    .collect();
                let json = out.join("camera_path.json");
                run::write_camera_path(&json, &path, fps)?;
                println!("{}\nwrote {}", report.summary(), json.display());
            } else {
                let mut seconds = 0.0;
                // Every N-th view, named by its index in the split.
                let mut written = 0usize;
                for (i, camera) in cameras.iter().enumerate().step_by(args.every.max(1)) {
                    let start = std::time::Instant::now();
                    let r = trainer.render_at(camera, background, at[i])?;
                    seconds += start.elapsed().as_secs_f64();
                    run::write_view(out, &format!("{i:03}"), &r)?;
                    written += 1;
                }
                println!(
                    "wrote {} views to {} ({} path, {:.0} ms per view, the first one's kernel \
                     compiles included)",
                    written,
                    out.display(),
                    trainer.render_path_name(),
                    1e3 * seconds / written.max(1) as f64
                );
            }
            Ok(true)
        }
        Command::View {
            checkpoint,
            data,
            read,
            render_path,
            seconds,
            serve,
        } => {
            if seconds.is_some_and(|s| s.is_nan() || s <= 0.0) {
                return Err(vknerf::Error::Invalid(
                    "--seconds must be a positive number".into(),
                ));
            }
            let ctx = open(cli)?;
            let ck = vknerf::nerf::checkpoint::Checkpoint::load(checkpoint)?;
            let m = match data {
                Some(d) => model::model_from(&ctx, &load(d, Split::Train, &read.options(1))?, &ck)?,
                None => model::model_for_rendering(&ctx, &ck)?,
            };
            m.set_render_path(&ctx, render_path)?;
            println!("model {} (step {})", m.config().summary(), m.step_count());
            let mut viewer = serve.start(m.as_ref(), false)?;
            println!(
                "the first frames compile the render kernels (on a CPU device up to a minute the \
                 first time); Ctrl-C stops"
            );
            let start = std::time::Instant::now();
            viewer.serve(m.as_ref(), |_| {
                seconds.is_some_and(|s| start.elapsed().as_secs_f64() >= s)
            })?;
            let c = viewer.counters();
            println!(
                "served {} camera requests: {} levels rendered, {} cancelled, {} refused",
                c.requests, c.rendered, c.cancelled, c.refused
            );
            Ok(true)
        }
        Command::Eval(args) => {
            let ViewArgs {
                split,
                out,
                downscale,
                ..
            } = args;
            let data = args.data("eval")?;
            let ctx = open(cli)?;
            let mut dataset = load_named(data, split, &args.read.options(*downscale))?;
            dataset.frames = dataset
                .frames
                .into_iter()
                .step_by(args.every.max(1))
                .collect();
            let dataset = with_scales(dataset, args.multiscale)?;
            let trainer = args.model(&ctx, &dataset)?;
            let summary =
                run::evaluate_at(trainer.as_ref(), &dataset, Some(out), args.frame_index())?;
            for v in &summary.views {
                println!(
                    "{:>4}  {:6.2} dB  SSIM {:.4}  1/{}  {}",
                    v.index, v.psnr, v.ssim, v.scale, v.file
                );
            }
            print_scales(&summary);
            println!(
                "mean  {:6.2} dB  SSIM {:.4}{}",
                summary.mean_psnr,
                summary.mean_ssim,
                if summary.per_scale.is_empty() {
                    ""
                } else {
                    "  (average over scales)"
                }
            );
            let mut json = run::metrics_json(&ctx, None, Some(&summary));
            // Depth against the exact depth the generator writes, where every
            // view names one (each view at its own instant).
            let exact = !dataset.frames.is_empty()
                && dataset.frames.iter().all(|f| f.depth_file.is_some())
                && *downscale == 1
                && !args.multiscale
                && args.frame_index().is_none();
            if exact {
                let e = vknerf::geometry::depth_errors(
                    trainer.as_ref(),
                    &dataset,
                    vknerf::geometry::points::DepthKind::Expected,
                    0.5,
                )?;
                println!(
                    "depth (expected, opacity >= 0.5) against the exact depth: RMSE {:.4}, \
                     abs rel {:.4} over {} pixels ({} missed, {} spurious)",
                    e.rmse, e.abs_rel, e.pixels, e.missed, e.spurious
                );
                json["depth"] = serde_json::to_value(e).expect("plain data");
            }
            write_metrics(out, &json)?;
            Ok(true)
        }
        Command::Demo { out, seconds } => {
            let demo_start = std::time::Instant::now();
            let ctx = open(cli)?;
            println!("{}\n", ctx.info());
            let scene = out.join("scene");
            if !scene.join("transforms_train.json").is_file() {
                let g = vknerf::scene::generator::generate(&scene, &Default::default())?;
                println!(
                    "generated the built-in scene: {} ({} train views, {} px)",
                    g.dir.display(),
                    g.train,
                    g.size
                );
            }
            let train = load(&scene, Split::Train, &LoadOptions::default())?;
            let test = load(&scene, Split::Test, &LoadOptions::default())?;
            let cfg = ModelConfig::demo();
            let mut trainer = Trainer::new(&ctx, &train, &cfg, 0)?;
            println!("training for {seconds} s ...");
            let report = run::train(&mut trainer, Budget::Seconds(*seconds), out, 60.0, true)?;
            print_stages(&report);
            let views = out.join("test");
            let summary = run::evaluate(&trainer, &test, Some(&views))?;
            let video = VideoFormat::Auto.choose(&Ffmpeg::from_env())?;
            println!("{video}");
            let orbit = run::render_orbit(&trainer, &train, &out.join("orbit"), 24, &video, 12.0)?;
            println!("{}", orbit.summary());
            let metrics = out.join("metrics.json");
            let mut json = run::metrics_json(&ctx, Some(&report), Some(&summary));
            let total = demo_start.elapsed().as_secs_f64();
            json["demo_seconds"] = serde_json::json!(total);
            write_metrics(out, &json)?;
            println!(
                "\n{} steps in {:.0} s ({:.0} samples/s), after {:.1} s compiling kernels; \
                 {:.0} s in all\ntest PSNR {:.2} dB, SSIM {:.4} over {} views\n\
                 checkpoint: {}\ntest renders: {}\norbit: {}\nmetrics: {}",
                report.steps,
                report.train_seconds,
                report.samples_per_second,
                report.compile_seconds,
                total,
                summary.mean_psnr,
                summary.mean_ssim,
                summary.views.len(),
                report.checkpoint.display(),
                views.display(),
                orbit.path.display(),
                metrics.display()
            );
            Ok(true)
        }
        Command::Export {
            what,
            half,
            data,
            out,
            checkpoint,
            ..
        } if what == "checkpoint" || *half => {
            if what != "checkpoint" {
                return Err(vknerf::Error::Invalid(format!(
                    "export {what}: --half goes with `export checkpoint`"
                )));
            }
            if data.is_some() {
                return Err(vknerf::Error::Invalid(
                    "export checkpoint takes no --data: the checkpoint carries its scene and \
                     cameras"
                        .into(),
                ));
            }
            let [out] = out.as_slice() else {
                return Err(vknerf::Error::Invalid(
                    "export checkpoint: give exactly one --out (a .safetensors file)".into(),
                ));
            };
            let dtype = if *half { Dtype::F16 } else { Dtype::F32 };
            let report = checkpoint::export(checkpoint, out, dtype)?;
            println!("{}", report.summary());
            Ok(true)
        }
        Command::Export {
            what,
            half: _,
            checkpoint,
            data,
            read,
            frame,
            out,
            split,
            downscale,
            views,
            every,
            depth,
            min_opacity,
            voxel,
            knn,
            std_ratio,
            resolution,
            threshold,
            ascii,
            preview,
            preview_width,
        } => {
            let ctx = open(cli)?;
            let ck = Checkpoint::load_or_previous(checkpoint)?.0;
            // The cameras: the dataset's split, or the checkpoint's training cameras.
            let (trainer, cameras, background) = match data {
                Some(data) => {
                    let dataset = load_named(data, split, &read.options(*downscale))?;
                    let trainer = run::trainer_from(&ctx, &dataset, &ck)?;
                    let cameras: Vec<vknerf::data::Camera> =
                        dataset.frames.iter().map(|f| f.camera).collect();
                    (trainer, cameras, dataset.background)
                }
                None => {
                    let trainer = run::trainer_for_rendering(&ctx, &ck)?;
                    let cameras = trainer.scene.cameras();
                    let background = trainer.scene.background;
                    println!(
                        "no --data: the checkpoint's {} training cameras and scene",
                        cameras.len()
                    );
                    (trainer, cameras, background)
                }
            };
            let scene = trainer.scene.clone();
            let all = geometry::select_of(cameras.len(), views.as_deref(), "the chosen split")?;
            let chosen: Vec<usize> = all.into_iter().step_by(every.max(&1).to_owned()).collect();
            let format = if *ascii {
                geometry::files::PlyFormat::Ascii
            } else {
                geometry::files::PlyFormat::Binary
            };
            let one_out = || -> vknerf::Result<&PathBuf> {
                match out.as_slice() {
                    [one] => Ok(one),
                    _ => Err(vknerf::Error::Invalid(format!(
                        "export {what}: give exactly one --out"
                    ))),
                }
            };
            let start = std::time::Instant::now();
            match what.as_str() {
                "depth" => {
                    let dir = one_out()?;
                    for &i in &chosen {
                        let mut r = trainer.render(&cameras[i], background)?;
                        for d in r.depth.iter_mut().chain(r.median_depth.iter_mut()) {
                            *d = scene.distance_to(*d, *frame);
                        }
                        run::write_view(dir, &format!("{i:03}"), &r)?;
                    }
                    println!(
                        "wrote depth (expected and median EXR, preview PNG) of {} views to {}",
                        chosen.len(),
                        dir.display()
                    );
                }
                "points" => {
                    let path = one_out()?;
                    let opts = geometry::PointOptions {
                        views: Some(chosen),
                        kind: depth.parse().map_err(vknerf::Error::Invalid)?,
                        min_opacity: *min_opacity,
                        voxel: (*voxel > 0.0).then_some(*voxel),
                        knn: *knn,
                        std_ratio: *std_ratio,
                    };
                    let mut cloud =
                        geometry::point_cloud_from(&trainer, &cameras, background, &opts)?;
                    for p in &mut cloud.positions {
                        *p = scene.point_to(*p, *frame);
                    }
                    geometry::write_points(path, &cloud, format)?;
                    println!(
                        "wrote {} points to {} ({:.1} s)",
                        cloud.positions.len(),
                        path.display(),
                        start.elapsed().as_secs_f64()
                    );
                }
                "mesh" => {
                    let opts = geometry::MeshOptions {
                        resolution: *resolution,
                        threshold: *threshold,
                    };
                    let mut mesh = geometry::mesh(&ctx, &trainer, &opts)?;
                    for v in &mut mesh.vertices {
                        *v = scene.point_to(*v, *frame);
                    }
                    for path in out {
                        geometry::write_mesh(path, &mesh, format)?;
                        println!(
                            "wrote {} vertices, {} triangles to {} ({:.1} s)",
                            mesh.vertices.len(),
                            mesh.triangles.len(),
                            path.display(),
                            start.elapsed().as_secs_f64()
                        );
                    }
                    if let Some(png) = preview {
                        let cam =
                            scene.camera_to(&cameras[chosen.first().copied().unwrap_or(0)], *frame);
                        geometry::write_mesh_preview(png, &mesh, &cam, Some(*preview_width))?;
                        println!("wrote {}", png.display());
                    }
                }
                other => {
                    return Err(vknerf::Error::Invalid(format!(
                        "export '{other}': use depth, points, mesh or checkpoint"
                    )))
                }
            }
            Ok(true)
        }
        Command::GeometryEval {
            checkpoint,
            data,
            out,
            every,
            resolution,
            threshold,
            tau,
        } => {
            let ctx = open(cli)?;
            let train = load(data, Split::Train, &LoadOptions::default())?;
            let test = load(data, Split::Test, &LoadOptions::default())?;
            let trainer = run::trainer_from_checkpoint(&ctx, &train, checkpoint)?;
            let opts = geometry::GeometryEvalOptions {
                views: export_views(&train, None, *every)?,
                mesh: geometry::MeshOptions {
                    resolution: *resolution,
                    threshold: *threshold,
                },
                tau_share: *tau,
            };
            let start = std::time::Instant::now();
            let report = geometry::geometry_eval(&ctx, &trainer, &train, &test, &opts, out)?;
            println!(
                "{}",
                serde_json::to_string_pretty(&report).unwrap_or_default()
            );
            let mut metrics = run::metrics_json(&ctx, None, None);
            metrics["geometry"] = serde_json::to_value(&report).unwrap_or_default();
            metrics["geometry_seconds"] = start.elapsed().as_secs_f64().into();
            metrics["checkpoint"] = checkpoint.display().to_string().into();
            write_metrics(out, &metrics)?;
            Ok(true)
        }
        Command::Import {
            data,
            out,
            downscale,
            read,
        } => {
            let imported = vknerf::data::import(data, &read.options(*downscale), out)?;
            println!("data: {}", imported.description);
            println!(
                "wrote {} ({} frames; train on it with --data {})",
                imported.json.display(),
                imported.frames,
                out.display()
            );
            Ok(true)
        }
        Command::FitImage(args) => vknerf::fit_image::run_cli(args, &cli.device),
        Command::Info => {
            println!("{}", open(cli)?.info());
            Ok(true)
        }
        Command::Check { out } => {
            let ctx = open(cli)?;
            println!("{}\n", ctx.info());
            println!("kernel check: every kernel against its CPU oracle (reduced sizes)");
            let opts = BenchOptions {
                warmup: 1,
                repeats: 3,
                size_divisor: 16,
                probe: None,
            };
            let rows = bench::kernels::run_all(&ctx, &opts)?;
            print!("{}", bench::format_table(&rows));
            let path = out.join("kernels.json");
            let doc = serde_json::json!({
                "suite": "kernel-check",
                "device": ctx.info().name,
                "driver": ctx.info().driver,
                "stages": rows,
            });
            let text = serde_json::to_string_pretty(&doc).expect("JSON of plain data");
            vknerf::io::write_atomic(&path, text.as_bytes())?;
            let pass = rows.iter().all(|r| r.pass);
            println!(
                "\n{} of {} stages within tolerance; results in {}",
                rows.iter().filter(|r| r.pass).count(),
                rows.len(),
                path.display()
            );
            Ok(pass)
        }
    }
}

/// `render --camera-path F`: the path's cameras rendered to frames and a
/// video (`camera_path_NNN.png`, `camera_path.mp4` or `.gif`).
fn render_camera_path(
    cli: &Cli,
    render: &RenderArgs,
    file: &std::path::Path,
) -> vknerf::Result<bool> {
    let args = &render.view;
    if args.split != "test" {
        return Err(vknerf::Error::Invalid(format!(
            "--camera-path renders the path's cameras; drop --split {}",
            args.split
        )));
    }
    if render.width == Some(0) {
        return Err(vknerf::Error::Invalid(
            "--width must be at least 1 pixel".into(),
        ));
    }
    let path = run::read_camera_path(file)?;
    let fps = render.fps.unwrap_or(path.fps);
    let video = render
        .video
        .unwrap_or_default()
        .choose(&Ffmpeg::from_env())?;
    println!("{video}");
    let ctx = open(cli)?;
    let m = match &args.data {
        Some(d) => args.model(
            &ctx,
            &load(d, Split::Train, &args.read.options(args.downscale))?,
        )?,
        None => {
            let ck = vknerf::nerf::checkpoint::Checkpoint::load(&args.checkpoint)?;
            let m = model::model_for_rendering(&ctx, &ck)?;
            m.set_render_path(&ctx, &args.render_path)?;
            m
        }
    };
    let scene = m.scene();
    let cameras: Vec<vknerf::data::Camera> = path
        .cameras
        .iter()
        .map(|c| {
            let mut c = match args.coords() {
                ExportFrame::World => *c,
                ExportFrame::Capture => {
                    vknerf::data::Camera::new(c.intrinsics, scene.transform.c2w_to_world(&c.c2w))
                }
            };
            if let Some(w) = render.width {
                c.intrinsics = c.intrinsics.scaled_to_width(w);
            }
            c
        })
        .collect();
    let at = vec![args.frame_index(); cameras.len()];
    let report = run::render_video_at(
        m.as_ref(),
        "camera_path",
        &cameras,
        &at,
        scene.background,
        &args.out,
        &video,
        fps,
    )?;
    println!("{} (from {})", report.summary(), file.display());
    Ok(true)
}

/// Loads a split, turning the loader's error (which names file and field)
/// into the CLI's, and prints what was read (once per dataset and split).
fn load(
    path: &std::path::Path,
    split: Split,
    opts: &LoadOptions,
) -> vknerf::Result<vknerf::data::Dataset> {
    let d = vknerf::data::load_with(path, split, opts)?;
    println!("data ({split}): {}", d.description);
    Ok(d)
}

/// `load` with the split given by name (train, val or test).
fn load_named(
    path: &std::path::Path,
    split: &str,
    opts: &LoadOptions,
) -> vknerf::Result<vknerf::data::Dataset> {
    load(path, split.parse().map_err(vknerf::Error::Invalid)?, opts)
}

/// The frames an export uses: `views` (or all), then every `every`-th.
fn export_views(
    dataset: &vknerf::data::Dataset,
    views: Option<&[usize]>,
    every: usize,
) -> vknerf::Result<Vec<usize>> {
    let all = geometry::select_views(dataset, views)?;
    Ok(all.into_iter().step_by(every.max(1)).collect())
}

/// The split to report held-out figures on: val if present, else test.
fn held_out(path: &std::path::Path, opts: &LoadOptions) -> Option<vknerf::data::Dataset> {
    load(path, Split::Val, opts)
        .or_else(|_| load(path, Split::Test, opts))
        .ok()
}

/// `dataset` at Mip-NeRF's scales with `multiscale`, else as it is.
fn with_scales(
    dataset: vknerf::data::Dataset,
    multiscale: bool,
) -> vknerf::Result<vknerf::data::Dataset> {
    if !multiscale {
        return Ok(dataset);
    }
    let d = vknerf::data::multiscale::multiscale(
        &dataset,
        vknerf::data::multiscale::MULTISCALE_LEVELS,
    )?;
    println!(
        "multiscale: {} views ({} at each of 1, 1/2, 1/4, 1/8 scale)",
        d.frames.len(),
        dataset.frames.len()
    );
    Ok(d)
}

/// Each scale's means, for a multiscale summary.
fn print_scales(summary: &vknerf::eval::Summary) {
    for s in &summary.per_scale {
        println!(
            "scale 1/{:<2} {:6.2} dB  SSIM {:.4}  ({} views)",
            s.scale, s.mean_psnr, s.mean_ssim, s.views
        );
    }
}

/// The mean device time of each stage of a step.
fn print_stages(report: &run::TrainReport) {
    println!("per step (device ms, mean):");
    for (name, ms) in &report.stage_ms {
        println!("  {name:<32} {ms:>9.2}");
    }
}

/// Adds `extra`'s keys to the object `m`.
fn merge(m: &mut serde_json::Value, extra: &serde_json::Value) {
    if let (Some(m), Some(e)) = (m.as_object_mut(), extra.as_object()) {
        for (k, v) in e {
            m.insert(k.clone(), v.clone());
        }
    }
}

fn write_metrics(out: &std::path::Path, value: &serde_json::Value) -> vknerf::Result<()> {
    let path = out.join("metrics.json");
    vknerf::eval::output::write_metrics_json(&path, value)?;
    println!("wrote {}", path.display());
    Ok(())
}

/// With the validation layer on, says how many messages it reported so far
/// (and the first of them; `VKNERF_VALIDATION_PRINT=1` prints each as it
/// comes).
fn print_validation(ctx: &Context) {
    let Some(c) = ctx.validation_counts() else {
        return;
    };
    println!(
        "validation: {} message(s) ({} errors, {} warnings)",
        c.count, c.errors, c.warnings
    );
    if let Some(first) = ctx.validation_messages().first() {
        println!("  first: {first}");
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("vknerf: {e}");
            ExitCode::from(2)
        }
    }
}
