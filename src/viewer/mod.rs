//! The browser viewer (`vknerf view`, `vknerf train --view`): an HTTP server
//! on its own threads that serves one self-contained page (HTML and
//! JavaScript embedded in the binary) and hands the page's requests to the
//! thread that owns the Vulkan context, through a channel.
//!
//! An application serves its own model in four calls: [`Viewer::start`]
//! with a [`SceneJson`] of its scene, then on its Vulkan thread either
//! [`Viewer::serve`] (a model that does not train) or, between its own
//! steps, [`Viewer::poll`] and [`Viewer::render_next`] (what
//! [`TrainViewer`], the training loop's observer, does); [`Viewer::publish`]
//! shows training statistics on the page.
//!
//! Rendering is progressive: each camera the page sends renders at 1/8, 1/4,
//! 1/2 and full resolution ([`LEVELS`]), one level per [`Viewer::render_next`].
//! A camera that arrives before the last one reached full resolution
//! cancels it: its remaining levels are never rendered (a level already
//! rendering finishes first) and [`Counters::cancelled`] counts it. Frames go
//! to the page as PNG over HTTP long polling (`GET /api/frame?after=N`).
//! The endpoints are listed in `docs/viewer.md`.
//!
//! The server binds 127.0.0.1 unless [`ViewerOptions::bind_any`] asks for
//! every interface. Every request is checked on the HTTP thread: bad JSON, a
//! non-finite camera, a resolution above [`MAX_SIDE`] a side or
//! [`MAX_PIXELS`] in all get a 400 with the reason, and the server goes on.

pub mod protocol;
pub mod train;

use std::collections::VecDeque;
use std::io::Read;
use std::net::SocketAddr;
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use serde::Serialize;
use tiny_http::{Header, Method, Request, Response};

use crate::error::{Error, Result};
use crate::eval::output::{depth_preview_range, depth_preview_rgb8, to_rgb8};
use crate::nerf::depth::expected_depth;
use crate::nerf::model::Model;
use crate::nerf::run::StepEvent;
use crate::nerf::trainer::Rendered;

pub use protocol::{Action, Output, SceneJson, ViewRequest, LEVELS, MAX_PIXELS, MAX_SIDE};
pub use train::TrainViewer;

/// The page: HTML, CSS and JavaScript in one file, no external resources.
pub const PAGE: &str = include_str!("page.html");

/// The default port (nerfstudio's viewer uses the same).
pub const DEFAULT_PORT: u16 = 7007;

/// The largest JSON body a request may carry.
const MAX_JSON_BYTES: usize = 64 << 10;

/// The largest snapshot (`POST /api/snapshot`) a page may send.
const MAX_SNAPSHOT_BYTES: usize = 32 << 20;

/// Snapshots kept (the oldest go first).
const MAX_SNAPSHOTS: usize = 16;

/// Points of the loss / PSNR history kept for the chart; beyond this every
/// other point is dropped.
const MAX_HISTORY: usize = 2000;

/// How long `GET /api/frame` waits for a new frame before answering 204.
const LONG_POLL: Duration = Duration::from_secs(1);

/// How the server listens.
#[derive(Debug, Clone)]
pub struct ViewerOptions {
    /// TCP port (0: any free one; [`Viewer::addr`] says which).
    pub port: u16,
    /// Listen on every interface (0.0.0.0) instead of 127.0.0.1 only.
    pub bind_any: bool,
    /// HTTP worker threads (each long-polling page holds one while it waits).
    pub workers: usize,
}

impl Default for ViewerOptions {
    fn default() -> Self {
        ViewerOptions {
            port: DEFAULT_PORT,
            bind_any: false,
            workers: 6,
        }
    }
}

/// What the server has done, for `GET /api/status` and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Camera requests accepted.
    pub requests: u64,
    /// Progressive levels rendered.
    pub rendered: u64,
    /// Requests dropped before their full-resolution level because a newer
    /// camera came.
    pub cancelled: u64,
    /// Requests refused with a 400 (malformed, non-finite, above the cap).
    pub refused: u64,
}

/// The training statistics the page shows.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrainStats {
    /// The model's step count.
    pub step: u32,
    /// The last loss read back.
    pub loss: Option<f32>,
    /// PSNR estimated from the loss (dB; see [`psnr_estimate`]).
    pub psnr: Option<f64>,
    /// Samples trained per second.
    pub samples_per_second: f64,
    /// Seconds left at the run's pace.
    pub eta_seconds: f64,
    /// The fraction of the budget spent.
    pub fraction: f64,
    /// Whether the page paused training.
    pub paused: bool,
    /// Whether training has finished.
    pub finished: bool,
    /// The step of the last checkpoint the page asked for, once written or
    /// requested.
    pub saved_step: Option<u32>,
}

/// PSNR estimated from a training loss: below the Huber threshold the loss
/// is half the squared error summed over 3 channels, so MSE ~ 2 loss / 3
/// (the estimate `vknerf train` prints).
pub fn psnr_estimate(loss: f32) -> f64 {
    -10.0 * (2.0 * loss as f64 / 3.0).max(1e-12).log10()
}

/// A frame the page displayed and sent back (`POST /api/snapshot`, the
/// page's self-test; see `docs/viewer.md`).
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// The page's label for it (`X-Snapshot-Tag`).
    pub tag: String,
    /// The camera it shows (`X-Camera`, a [`ViewRequest`] as JSON).
    pub camera: ViewRequest,
    /// The id of the camera request it is the frame of (`X-Camera-Id`).
    pub camera_id: u64,
    /// The PNG the page encoded from what it displayed.
    pub png: Vec<u8>,
}

/// A rendered level as the page gets it.
#[derive(Debug)]
struct Frame {
    seq: u64,
    camera_id: u64,
    level: u32,
    width: u32,
    height: u32,
    ms: f64,
    png: Vec<u8>,
}

/// What the HTTP threads and the render thread share.
#[derive(Default)]
struct State {
    scene: String,
    stats: TrainStats,
    history: Vec<[f64; 3]>,
    frame: Option<Arc<Frame>>,
    counters: Counters,
    snapshots: VecDeque<Snapshot>,
    next_camera: u64,
    closing: bool,
    training: bool,
}

struct Shared {
    state: Mutex<State>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A worker that panicked leaves plain data behind; go on with it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// What the HTTP threads send the render thread.
enum Msg {
    Camera(u64, ViewRequest),
    Control(Action),
}

/// The camera being rendered and its next level.
struct Job {
    id: u64,
    request: ViewRequest,
    next: usize,
}

/// The viewer's server: its HTTP threads run from [`Viewer::start`] until
/// it is dropped; the calls that render run on the caller's thread.
pub struct Viewer {
    server: Arc<tiny_http::Server>,
    shared: Arc<Shared>,
    rx: Receiver<Msg>,
    workers: Vec<JoinHandle<()>>,
    addr: SocketAddr,
    job: Option<Job>,
    frames: u64,
}

impl Viewer {
    /// Starts serving the page for `scene` on `options`' port (127.0.0.1,
    /// or every interface with `bind_any`). The error names the address when
    /// it cannot be bound (a port in use: pass another with `--port`).
    pub fn start(options: &ViewerOptions, scene: &SceneJson) -> Result<Viewer> {
        let ip = if options.bind_any {
            [0, 0, 0, 0]
        } else {
            [127, 0, 0, 1]
        };
        let want = SocketAddr::from((ip, options.port));
        let server = tiny_http::Server::http(want).map_err(|e| {
            Error::Invalid(format!(
                "viewer: cannot listen on {want}: {e} (is the port in use? pass another with --port)"
            ))
        })?;
        let addr = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| Error::Invalid("viewer: the server has no IP address".into()))?;
        let server = Arc::new(server);
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                scene: serde_json::to_string(scene).expect("plain data"),
                training: scene.mode == "train",
                next_camera: 1,
                ..State::default()
            }),
            changed: Condvar::new(),
        });
        let (tx, rx) = channel();
        let workers = (0..options.workers.max(2))
            .map(|i| {
                let (server, shared, tx) = (server.clone(), shared.clone(), tx.clone());
                std::thread::Builder::new()
                    .name(format!("viewer-http-{i}"))
                    .spawn(move || worker(&server, &shared, &tx))
                    .map_err(|e| Error::Invalid(format!("viewer: cannot start a thread: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Viewer {
            server,
            shared,
            rx,
            workers,
            addr,
            job: None,
            frames: 0,
        })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address (`http://127.0.0.1:PORT/`; with `bind_any`, this
    /// machine's loopback address still).
    pub fn url(&self) -> String {
        let port = self.addr.port();
        if self.addr.ip().is_unspecified() {
            format!("http://127.0.0.1:{port}/")
        } else {
            format!("http://{}:{port}/", self.addr.ip())
        }
    }

    /// What the server has done so far.
    pub fn counters(&self) -> Counters {
        self.shared.lock().counters
    }

    /// The frames the page sent back, oldest first.
    pub fn snapshots(&self) -> Vec<Snapshot> {
        self.shared.lock().snapshots.iter().cloned().collect()
    }

    /// Takes the requests that came since the last call: a new camera
    /// replaces the one being rendered (counted as cancelled when it had
    /// not reached full resolution); returns the buttons pressed, in order.
    pub fn poll(&mut self) -> Vec<Action> {
        let mut actions = Vec::new();
        while let Ok(msg) = self.rx.try_recv() {
            self.take(msg, &mut actions);
        }
        actions
    }

    /// [`Viewer::poll`], waiting up to `timeout` for a first request when
    /// none is queued.
    pub fn wait(&mut self, timeout: Duration) -> Vec<Action> {
        let mut actions = Vec::new();
        match self.rx.recv_timeout(timeout) {
            Ok(msg) => self.take(msg, &mut actions),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {}
        }
        actions.extend(self.poll());
        actions
    }

    fn take(&mut self, msg: Msg, actions: &mut Vec<Action>) {
        match msg {
            Msg::Camera(id, request) => {
                if self.job.take().is_some() {
                    self.shared.lock().counters.cancelled += 1;
                }
                let next = if request.progressive {
                    0
                } else {
                    LEVELS.len() - 1
                };
                self.job = Some(Job { id, request, next });
            }
            Msg::Control(a) => actions.push(a),
        }
    }

    /// Whether a level is waiting to be rendered.
    pub fn has_work(&self) -> bool {
        self.job.is_some()
    }

    /// Renders the current camera's next progressive level with `model` and
    /// hands it to the page; returns the seconds it took (0 when there was
    /// nothing to render). Call it on the thread that owns the Vulkan
    /// context.
    pub fn render_next(&mut self, model: &dyn Model) -> Result<f64> {
        let Some(job) = self.job.as_mut() else {
            return Ok(0.0);
        };
        let start = Instant::now();
        let level = LEVELS[job.next];
        let camera = job.request.camera(level);
        let background = model.scene().background;
        let r = model.render(&camera, background)?;
        let png = encode_view(&r, job.request.output)?;
        let seconds = start.elapsed().as_secs_f64();
        self.frames += 1;
        let frame = Frame {
            seq: self.frames,
            camera_id: job.id,
            level,
            width: r.width,
            height: r.height,
            ms: 1e3 * seconds,
            png,
        };
        job.next += 1;
        if job.next == LEVELS.len() {
            self.job = None;
        }
        let mut s = self.shared.lock();
        s.counters.rendered += 1;
        s.frame = Some(Arc::new(frame));
        drop(s);
        self.shared.changed.notify_all();
        Ok(seconds)
    }

    /// Serves `model` (one that is not training) until `until` returns
    /// true: renders every level the page asks for, waiting for requests in
    /// between. `until` is asked after every level and at least every 100
    /// ms. Buttons that only a training run has are refused on the HTTP side.
    pub fn serve(
        &mut self,
        model: &dyn Model,
        mut until: impl FnMut(&Viewer) -> bool,
    ) -> Result<()> {
        while !until(self) {
            if self.has_work() {
                self.render_next(model)?;
                self.poll();
            } else {
                self.wait(Duration::from_millis(100));
            }
        }
        Ok(())
    }

    /// Shows a training step's statistics on the page (the loss and PSNR
    /// join the chart's history when the step read the loss back).
    pub fn publish(&self, event: &StepEvent, paused: bool) {
        let mut s = self.shared.lock();
        s.stats.step = event.step;
        s.stats.loss = event.last_loss;
        s.stats.psnr = event.last_loss.map(psnr_estimate);
        s.stats.samples_per_second = event.samples_per_second;
        s.stats.eta_seconds = event.eta_seconds();
        s.stats.fraction = event.fraction;
        s.stats.paused = paused;
        if let Some(l) = event.loss {
            s.history
                .push([event.step as f64, l as f64, psnr_estimate(l)]);
            if s.history.len() > MAX_HISTORY {
                let kept: Vec<[f64; 3]> = s.history.iter().step_by(2).copied().collect();
                s.history = kept;
            }
        }
    }

    /// Marks training finished (the page stops offering its buttons).
    pub fn finish_training(&self) {
        self.shared.lock().stats.finished = true;
    }

    /// Records that a checkpoint was asked for (or written) at `step`.
    pub fn note_saved(&self, step: u32) {
        self.shared.lock().stats.saved_step = Some(step);
    }

    /// Records whether training is paused.
    pub fn set_paused(&self, paused: bool) {
        self.shared.lock().stats.paused = paused;
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        self.shared.lock().closing = true;
        self.shared.changed.notify_all();
        for _ in &self.workers {
            self.server.unblock();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

/// The PNG of a rendered view: its colour, or its expected depth coloured
/// from the nearest to the farthest depth where the view is opaque.
fn encode_view(r: &Rendered, output: Output) -> Result<Vec<u8>> {
    let pixels = match output {
        Output::Rgb => to_rgb8(&r.rgb),
        Output::Depth => {
            let depth = expected_depth(r);
            // No opaque pixel, or one depth only: any range draws it.
            let (near, far) = depth_preview_range(&depth, Some(&r.opacity)).unwrap_or((0.0, 1.0));
            depth_preview_rgb8(&depth, Some(&r.opacity), near, far)
        }
    };
    let mut png = Vec::new();
    PngEncoder::new_with_quality(&mut png, CompressionType::Fast, FilterType::Sub)
        .write_image(&pixels, r.width, r.height, ExtendedColorType::Rgb8)
        .map_err(|e| Error::Invalid(format!("viewer: encoding a frame as PNG: {e}")))?;
    Ok(png)
}

/// One HTTP thread: answers requests until the server is unblocked.
fn worker(server: &tiny_http::Server, shared: &Shared, tx: &Sender<Msg>) {
    while let Ok(rq) = server.recv() {
        if shared.lock().closing {
            let _ = rq.respond(Response::empty(503));
            break;
        }
        handle(rq, shared, tx);
    }
}

fn header(name: &str, value: &str) -> Header {
    Header::from_bytes(name.as_bytes(), value.as_bytes()).expect("ASCII header")
}

fn json_response(code: u16, value: &serde_json::Value) -> Response<std::io::Cursor<Vec<u8>>> {
    Response::from_data(value.to_string().into_bytes())
        .with_status_code(code)
        .with_header(header("Content-Type", "application/json"))
        .with_header(header("Cache-Control", "no-store"))
}

fn error_response(code: u16, message: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    json_response(code, &serde_json::json!({ "error": message }))
}

/// Reads a request's body, at most `limit` bytes.
fn body(rq: &mut Request, limit: usize) -> std::result::Result<Vec<u8>, (u16, String)> {
    let mut buf = Vec::new();
    rq.as_reader()
        .take(limit as u64 + 1)
        .read_to_end(&mut buf)
        .map_err(|e| (400, format!("reading the request body: {e}")))?;
    if buf.len() > limit {
        return Err((413, format!("request body above {limit} bytes")));
    }
    Ok(buf)
}

fn header_value(rq: &Request, name: &str) -> Option<String> {
    rq.headers()
        .iter()
        .find(|h| h.field.as_str().as_str().eq_ignore_ascii_case(name))
        .map(|h| h.value.as_str().to_string())
}

/// Answers one request. Nothing here can take the server down: every
/// failure is a response.
fn handle(mut rq: Request, shared: &Shared, tx: &Sender<Msg>) {
    let url = rq.url().to_string();
    let (path, query) = url.split_once('?').unwrap_or((&url, ""));
    let method = rq.method().clone();
    let refuse = |code: u16, msg: &str| {
        if code == 400 {
            shared.lock().counters.refused += 1;
        }
        error_response(code, msg)
    };
    let response = match (&method, path) {
        (Method::Get, "/" | "/index.html") => Response::from_data(PAGE.as_bytes().to_vec())
            .with_header(header("Content-Type", "text/html; charset=utf-8"))
            .with_header(header("Cache-Control", "no-store")),
        (Method::Get, "/api/scene") => Response::from_data(shared.lock().scene.clone().into_bytes())
            .with_header(header("Content-Type", "application/json")),
        (Method::Get, "/api/status") => {
            let s = shared.lock();
            json_response(
                200,
                &serde_json::json!({
                    "training": s.training,
                    "stats": s.stats,
                    "history": s.history,
                    "counters": s.counters,
                    "snapshots": s.snapshots.len(),
                }),
            )
        }
        (Method::Post, "/api/camera") => match body(&mut rq, MAX_JSON_BYTES) {
            Err((code, m)) => refuse(code, &m),
            Ok(b) => match ViewRequest::parse(&b) {
                Err(m) => refuse(400, &m),
                Ok(req) => {
                    let id = {
                        let mut s = shared.lock();
                        s.counters.requests += 1;
                        s.next_camera += 1;
                        s.next_camera - 1
                    };
                    match tx.send(Msg::Camera(id, req)) {
                        Ok(()) => json_response(200, &serde_json::json!({ "id": id })),
                        Err(_) => error_response(503, "the viewer is shutting down"),
                    }
                }
            },
        },
        (Method::Post, "/api/control") => match body(&mut rq, MAX_JSON_BYTES) {
            Err((code, m)) => refuse(code, &m),
            Ok(b) => match protocol::ControlRequest::parse(&b) {
                Err(m) => refuse(400, &m),
                Ok(_) if !shared.lock().training => error_response(
                    409,
                    "nothing is training: pause, resume and checkpoint apply to vknerf train --view",
                ),
                Ok(c) => match tx.send(Msg::Control(c.action)) {
                    Ok(()) => json_response(200, &serde_json::json!({ "ok": true })),
                    Err(_) => error_response(503, "the viewer is shutting down"),
                },
            },
        },
        (Method::Get, "/api/frame") => return frame_response(rq, shared, query),
        (Method::Post, "/api/snapshot") => {
            let camera = header_value(&rq, "X-Camera")
                .ok_or_else(|| "snapshot: no X-Camera header".to_string())
                .and_then(|c| ViewRequest::parse(c.as_bytes()));
            let camera_id = header_value(&rq, "X-Camera-Id").and_then(|v| v.parse().ok());
            let tag = header_value(&rq, "X-Snapshot-Tag").unwrap_or_default();
            match (camera, camera_id, body(&mut rq, MAX_SNAPSHOT_BYTES)) {
                (Err(m), _, _) => refuse(400, &m),
                (_, None, _) => refuse(400, "snapshot: no X-Camera-Id header"),
                (_, _, Err((code, m))) => refuse(code, &m),
                (Ok(camera), Some(camera_id), Ok(png)) => {
                    let mut s = shared.lock();
                    if s.snapshots.len() == MAX_SNAPSHOTS {
                        s.snapshots.pop_front();
                    }
                    s.snapshots.push_back(Snapshot {
                        tag,
                        camera,
                        camera_id,
                        png,
                    });
                    json_response(200, &serde_json::json!({ "ok": true }))
                }
            }
        }
        (_, "/" | "/index.html" | "/api/scene" | "/api/status" | "/api/frame") => {
            error_response(405, &format!("{path} takes GET"))
        }
        (_, "/api/camera" | "/api/control" | "/api/snapshot") => {
            error_response(405, &format!("{path} takes POST"))
        }
        _ => error_response(404, &format!("no such page: {path}")),
    };
    let _ = rq.respond(response);
}

/// `GET /api/frame?after=N`: the newest frame once its sequence number is
/// above `N` (waiting up to [`LONG_POLL`]), else 204.
fn frame_response(rq: Request, shared: &Shared, query: &str) {
    let after = query
        .split('&')
        .find_map(|kv| kv.strip_prefix("after="))
        .map(|v| v.parse::<u64>());
    let after = match after {
        None => 0,
        Some(Ok(n)) => n,
        Some(Err(_)) => {
            shared.lock().counters.refused += 1;
            let _ = rq.respond(error_response(
                400,
                "frame request: after= takes a frame number (0, 1, ...)",
            ));
            return;
        }
    };
    let deadline = Instant::now() + LONG_POLL;
    let mut s = shared.lock();
    let frame = loop {
        if let Some(f) = s.frame.as_ref().filter(|f| f.seq > after) {
            break Some(f.clone());
        }
        let now = Instant::now();
        if s.closing || now >= deadline {
            break None;
        }
        s = shared
            .changed
            .wait_timeout(s, deadline - now)
            .unwrap_or_else(|e| e.into_inner())
            .0;
    };
    drop(s);
    let response = match frame {
        None => Response::from_data(Vec::new()).with_status_code(204),
        Some(f) => Response::from_data(f.png.clone())
            .with_header(header("Content-Type", "image/png"))
            .with_header(header("Cache-Control", "no-store"))
            .with_header(header("X-Frame-Seq", &f.seq.to_string()))
            .with_header(header("X-Camera-Id", &f.camera_id.to_string()))
            .with_header(header("X-Level", &f.level.to_string()))
            .with_header(header("X-Frame-Width", &f.width.to_string()))
            .with_header(header("X-Frame-Height", &f.height.to_string()))
            .with_header(header("X-Render-Ms", &format!("{:.1}", f.ms))),
    };
    let _ = rq.respond(response);
}
