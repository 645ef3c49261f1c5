//! The browser viewer: its page in a real headless Chromium against a server
//! on a tiny trained model (the frame the page shows against `vknerf render
//! --camera-path` and `Model::render` of the same camera; a camera move
//! changes the image and cancels the stale request); the server's refusals
//! of malformed requests; a pause from the page leaves a seconds budget
//! whole; the camera-path JSON round trip. Fails (never skips) without
//! Chromium: tools/setup.sh installs it.

use crate::common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use vknerf::data::{Camera, Intrinsics};
use vknerf::eval::output::to_rgb8;
use vknerf::nerf::model::Model;
use vknerf::nerf::run::{self, Budget, TrainObserver};
use vknerf::nerf::trainer::Trainer;
use vknerf::viewer::{SceneJson, TrainViewer, Viewer, ViewerOptions, LEVELS, MAX_PIXELS, MAX_SIDE};

/// Chromium: `VKNERF_CHROMIUM`, else `chromium` or `chromium-browser` on
/// PATH. Panics, saying to run tools/setup.sh, when there is none.
fn chromium() -> PathBuf {
    if let Some(p) = std::env::var_os("VKNERF_CHROMIUM") {
        return PathBuf::from(p);
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    for dir in std::env::split_paths(&path) {
        for name in ["chromium", "chromium-browser"] {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    panic!(
        "Chromium is not installed (no chromium or chromium-browser on PATH, no VKNERF_CHROMIUM): \
         the viewer's browser test needs it; run tools/setup.sh"
    );
}

/// The PNG's pixels as RGB8, and its size.
fn rgb8(png: &[u8]) -> (u32, u32, Vec<u8>) {
    let img = image::load_from_memory(png).unwrap().into_rgb8();
    (img.width(), img.height(), img.into_raw())
}

/// The largest and the mean absolute difference of two RGB8 images, in
/// 8-bit levels.
fn diff(a: &[u8], b: &[u8]) -> (u8, f64) {
    assert_eq!(a.len(), b.len(), "images of different sizes");
    let d = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y));
    let max = d.clone().max().unwrap_or(0);
    let mean = d.map(f64::from).sum::<f64>() / a.len().max(1) as f64;
    (max, mean)
}

/// Training steps of the browser test's model (enough for the objects to
/// show, so that a camera move changes the image).
const STEPS: usize = 24;

/// The browser test; then, on the same model (its kernels compiled once,
/// which is most of the test's time), the pause check
/// ([`a_pause_from_the_page_does_not_spend_a_seconds_budget`]).
#[test]
fn the_page_in_headless_chromium_shows_the_model_and_a_camera_move_cancels_the_stale_request() {
    let browser = chromium();
    let t0 = Instant::now();
    let dir = common::TempDir::new("browser");
    let train = common::generated_train(&dir.path().join("scene"), 12, 32, 2);
    let ckpt = dir.path().join("checkpoint.safetensors");
    // `vknerf render --camera-path` of the first training camera, started
    // once the checkpoint is written and waited for at the end.
    let path_file = dir.path().join("camera_path.json");
    run::write_camera_path(&path_file, &[train.frames[0].camera], 12.0).unwrap();
    let render_out = dir.path().join("render");
    let ctx = common::context();
    let (snapshots, counters, renders, cli_render) = {
        let mut trainer = Trainer::new(&ctx, &train, &common::tiny_config(), 3).unwrap();
        for _ in 0..STEPS {
            trainer.step(false).unwrap();
        }
        trainer.checkpoint().unwrap().save(&ckpt).unwrap();
        eprintln!(
            "scene and {STEPS} steps: {:.1} s",
            t0.elapsed().as_secs_f64()
        );
        let cli_render = Command::new(env!("CARGO_BIN_EXE_vknerf"))
            .args(["render", "--video", "gif", "--checkpoint"])
            .arg(&ckpt)
            .arg("--camera-path")
            .arg(&path_file)
            .arg("--out")
            .arg(&render_out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let scene = SceneJson::of(trainer.scene(), "tiny", false);
        let options = ViewerOptions {
            port: 0,
            ..Default::default()
        };
        let mut viewer = Viewer::start(&options, &scene).unwrap();
        assert!(viewer.addr().ip().is_loopback(), "{}", viewer.addr());
        let profile = dir.path().join("chromium-profile");
        let log = std::fs::File::create(dir.path().join("chromium.log")).unwrap();
        // The page's self-test: the first training camera at full
        // resolution, sent back; then two orbits of 60 px in a row (the
        // first goes stale) and the second's full frame, sent back.
        let mut child = Command::new(&browser)
            .args([
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--window-size=640,480",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(format!("{}?selftest=60", viewer.url()))
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| {
                panic!("cannot run {}: {e}; run tools/setup.sh", browser.display())
            });
        let start = Instant::now();
        let served = viewer.serve(&trainer, |v| {
            v.snapshots().len() >= 2 || start.elapsed() > Duration::from_secs(40)
        });
        let _ = child.kill();
        let _ = child.wait();
        served.unwrap();
        let snapshots = viewer.snapshots();
        let chrome_log =
            std::fs::read_to_string(dir.path().join("chromium.log")).unwrap_or_default();
        assert_eq!(
            snapshots.len(),
            2,
            "the page sent {} of its 2 frames back in {:.0} s; counters {:?}; Chromium said:\n{}",
            snapshots.len(),
            start.elapsed().as_secs_f64(),
            viewer.counters(),
            chrome_log
        );
        eprintln!(
            "browser round trip in {:.1} s, {:?}",
            start.elapsed().as_secs_f64(),
            viewer.counters()
        );
        let bg = trainer.scene().background;
        let renders: Vec<Vec<u8>> = snapshots
            .iter()
            .map(|s| to_rgb8(&trainer.render(&s.camera.camera(1), bg).unwrap().rgb))
            .collect();
        let counters = viewer.counters();
        drop(viewer);
        // On the same model, its kernels compiled once: while the render
        // process works, a pause from the page during a seconds budget.
        let pause_out = dir.path().join("pause");
        a_pause_from_the_page_does_not_spend_a_seconds_budget(&ctx, &mut trainer, &pause_out);
        (snapshots, counters, renders, cli_render)
    };
    common::finish(ctx);

    // The page starts at the first training camera, at its size.
    let first = train.frames[0].camera;
    let (initial, moved) = (&snapshots[0], &snapshots[1]);
    assert_eq!(
        (initial.tag.as_str(), moved.tag.as_str()),
        ("initial", "moved")
    );
    assert_eq!(
        (initial.camera.width, initial.camera.height),
        (first.intrinsics.width, first.intrinsics.height)
    );
    let cam0 = initial.camera.camera(1);
    let worst = (cam0.c2w - first.c2w)
        .abs()
        .to_cols_array()
        .into_iter()
        .fold(0.0, f32::max);
    assert!(
        worst < 1e-4,
        "the page's first camera is off the training camera's by {worst}"
    );
    assert!((cam0.intrinsics.fy - first.intrinsics.fy).abs() < 1e-2 * first.intrinsics.fy);

    // The bound: a frame goes to the page as an 8-bit PNG and comes back
    // through a canvas, which Chromium draws without colour conversion (an
    // untagged PNG is sRGB, as the canvas is): equal to the render's 8-bit
    // values up to one level, and at most 0.05 levels on average.
    let (w, h, shown) = rgb8(&initial.png);
    assert_eq!((w, h), (initial.camera.width, initial.camera.height));
    let (max, mean) = diff(&shown, &renders[0]);
    eprintln!("initial frame vs Model::render: max {max}, mean {mean:.4} levels");
    assert!(
        max <= 1 && mean <= 0.05,
        "initial frame vs Model::render: max {max}, mean {mean}"
    );

    // The first training camera through `vknerf render --camera-path`
    // (another process, on the checkpoint written above; run while the
    // browser was at work): the page's frame within the same bound, plus
    // what the page's rounding of the camera may flip (an edge pixel here
    // and there: at most 0.1 levels on average).
    let o = cli_render.wait_with_output().unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success(),
        "vknerf render --camera-path failed:\n{text}"
    );
    common::assert_contains(&text, &["camera_path.gif", "rendered 1 frames"]);
    let cli = image::open(render_out.join("camera_path_000.png"))
        .unwrap()
        .into_rgb8();
    assert_eq!((cli.width(), cli.height()), (w, h));
    let (max, mean) = diff(&shown, cli.as_raw());
    eprintln!("initial frame vs vknerf render: max {max}, mean {mean:.4} levels");
    assert!(
        max <= 8 && mean <= 0.1,
        "initial frame vs vknerf render: max {max}, mean {mean}"
    );

    // The move: another camera, another image, and the page shows exactly
    // what the model renders there.
    let moved_cam = moved.camera.camera(1);
    assert!(
        moved_cam.origin().distance(cam0.origin()) > 0.1,
        "the page's camera did not move"
    );
    assert!(
        moved.camera_id > initial.camera_id + 1,
        "ids {} {}",
        initial.camera_id,
        moved.camera_id
    );
    let (_, _, after) = rgb8(&moved.png);
    let (max, mean) = diff(&after, &renders[1]);
    assert!(
        max <= 1 && mean <= 0.05,
        "moved frame vs Model::render: max {max}, mean {mean}"
    );
    eprintln!("moved frame vs Model::render: max {max}, mean {mean:.4} levels");
    let changed = shown
        .chunks(3)
        .zip(after.chunks(3))
        .filter(|(a, b)| a.iter().zip(*b).any(|(x, y)| x.abs_diff(*y) > 16))
        .count();
    eprintln!("the move changed {changed} of {} pixels", shown.len() / 3);
    assert!(
        changed * 20 > shown.len() / 3,
        "the move changed only {changed} of {} pixels by more than 16 levels",
        shown.len() / 3
    );
    // Two moves in a row: the first was superseded before its full
    // resolution, and the server says so.
    assert!(
        counters.cancelled >= 1,
        "no stale request cancelled: {counters:?}"
    );
    assert!(counters.rendered >= 2 * LEVELS.len() as u64, "{counters:?}");
    assert_eq!(counters.refused, 0, "{counters:?}");
}

/// The pause check's budget (seconds of training) and the seconds the
/// page holds training paused: longer than the budget, so that a run whose
/// clock counted the pause would stop at its first step.
const BUDGET_SECONDS: f64 = 1.0;
const PAUSE_SECONDS: f64 = 2.0;

/// A pause from the page does not spend a seconds budget: `trainer` trains
/// for [`BUDGET_SECONDS`] under a [`TrainViewer`] (its checkpoints into
/// `out`) while another thread, as the page does, presses Pause, waits
/// [`PAUSE_SECONDS`] once the status says paused, and presses Resume. The
/// run trains on after the pause until the budget is spent, and reports
/// the pause apart (`TrainReport::held`, `metrics.json`'s
/// `paused_seconds`, the checkpoint's training seconds without it).
fn a_pause_from_the_page_does_not_spend_a_seconds_budget(
    ctx: &vknerf::vk::Context,
    trainer: &mut Trainer,
    out: &Path,
) {
    let scene = SceneJson::of(trainer.scene(), "tiny", true);
    let options = ViewerOptions {
        port: 0,
        ..Default::default()
    };
    let mut viewer = Viewer::start(&options, &scene).unwrap();
    let addr = viewer.addr();
    let page = std::thread::spawn(move || {
        let pause = http(addr, "POST", "/api/control", "{\"action\": \"pause\"}");
        assert_eq!(pause.0, 200, "{pause:?}");
        let asked = Instant::now();
        loop {
            let (_, status) = http(addr, "GET", "/api/status", "");
            let status: serde_json::Value = serde_json::from_str(&status).unwrap();
            if status["stats"]["paused"] == true {
                break;
            }
            assert!(
                asked.elapsed() < Duration::from_secs(120),
                "training never paused: {status}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_secs_f64(PAUSE_SECONDS));
        let resume = http(addr, "POST", "/api/control", "{\"action\": \"resume\"}");
        assert_eq!(resume.0, 200, "{resume:?}");
    });
    let report = {
        let mut watcher = TrainViewer::new(&mut viewer, out.join("checkpoint.safetensors"));
        let mut observers: [&mut dyn TrainObserver; 1] = [&mut watcher];
        run::train_observed(
            trainer,
            Budget::Seconds(BUDGET_SECONDS),
            out,
            1e9,
            false,
            &mut observers,
        )
        .unwrap()
    };
    page.join().unwrap();
    eprintln!(
        "pause: {} steps, {:.2} s of training, held {:?}, {:.1} s wall",
        report.run_steps, report.train_seconds, report.held, report.wall_seconds,
    );
    assert!(
        report.held.paused >= PAUSE_SECONDS - 0.05,
        "paused {:?}",
        report.held
    );
    assert_eq!(report.held.working, 0.0, "no camera, no renders");
    assert!(
        report.run_steps >= 2,
        "the pause spent the budget: {} step(s)",
        report.run_steps
    );
    assert!(report.train_seconds >= BUDGET_SECONDS, "{report:?}");
    assert!(
        report.wall_seconds >= report.compile_seconds + report.train_seconds + report.held.paused,
        "{report:?}"
    );
    let metrics = run::metrics_json(ctx, Some(&report), None);
    assert_eq!(metrics["paused_seconds"], report.held.paused, "{metrics}");
    assert_eq!(metrics["observer_seconds"], 0.0, "{metrics}");
    let ck = vknerf::nerf::checkpoint::Checkpoint::load(&report.checkpoint).unwrap();
    let recorded = run::checkpoint_train_seconds(&ck);
    assert!(
        (recorded - report.train_seconds).abs() < 2e-3,
        "the checkpoint records {recorded} s, the run trained {} s",
        report.train_seconds
    );
}

/// One HTTP/1.1 request over a fresh connection: the status code and body.
fn http(addr: SocketAddr, method: &str, path: &str, body: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let text = String::from_utf8_lossy(&raw).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("not an HTTP response: {text}"));
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

/// A scene of one camera, without a model.
fn one_camera_scene() -> SceneJson {
    SceneJson {
        mode: "view",
        preset: "none".into(),
        cameras: Vec::new(),
        aabb: [[-1.0; 3], [1.0; 3]],
        background: [1.0; 3],
        max_side: MAX_SIDE,
        max_pixels: MAX_PIXELS,
        levels: LEVELS,
    }
}

#[test]
fn the_server_refuses_malformed_requests_with_the_reason_and_goes_on() {
    let options = ViewerOptions {
        port: 0,
        ..Default::default()
    };
    let mut viewer = Viewer::start(&options, &one_camera_scene()).unwrap();
    let addr = viewer.addr();
    let good = |patch: &str| {
        format!("{{\"c2w\": [1,0,0,0, 0,1,0,0, 0,0,1,3, 0,0,0,1], \"fov_y\": 40, {patch}}}")
    };
    let refusals = [
        ("{\"c2w\": [1, 2", "bad JSON"),
        // JSON.stringify writes NaN as null; a literal NaN is not JSON.
        (
            "{\"c2w\": [1,0,0,0, 0,1,0,null, 0,0,1,3, 0,0,0,1], \"fov_y\": 40, \"width\": 8, \"height\": 8}",
            "c2w[7] is null",
        ),
        (
            "{\"c2w\": [NaN,0,0,0, 0,1,0,0, 0,0,1,3, 0,0,0,1], \"fov_y\": 40, \"width\": 8, \"height\": 8}",
            "bad JSON",
        ),
        (&good("\"width\": 4096, \"height\": 8"), "above the cap"),
        (&good("\"width\": 2000, \"height\": 2000"), "above the cap"),
        (&good("\"width\": 8"), "missing field `height`"),
    ];
    for (i, (body, want)) in refusals.iter().enumerate() {
        let (code, text) = http(addr, "POST", "/api/camera", body);
        assert_eq!(code, 400, "request {i}: {text}");
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let error = json["error"].as_str().unwrap();
        assert!(
            error.contains(want),
            "request {i}: '{want}' not in '{error}'"
        );
        // And the server is still there.
        let (code, page) = http(addr, "GET", "/", "");
        assert_eq!(code, 200);
        assert!(page.contains("vknerf viewer"));
    }
    let (code, text) = http(
        addr,
        "POST",
        "/api/camera",
        &good("\"width\": 8, \"height\": 6"),
    );
    assert_eq!(code, 200, "{text}");
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["id"],
        1
    );
    assert!(viewer.poll().is_empty());
    assert!(viewer.has_work(), "the good camera reached the render side");
    let (code, text) = http(addr, "GET", "/api/frame?after=x", "");
    assert_eq!(code, 400, "{text}");
    let (code, text) = http(addr, "POST", "/api/control", "{\"action\": \"pause\"}");
    assert_eq!(code, 409, "nothing trains here: {text}");
    let (code, _) = http(addr, "POST", "/api/control", "{\"action\": \"jump\"}");
    assert_eq!(code, 400);
    assert_eq!(http(addr, "GET", "/nothing", "").0, 404);
    assert_eq!(http(addr, "GET", "/api/camera", "").0, 405);
    let (code, status) = http(addr, "GET", "/api/status", "");
    assert_eq!(code, 200);
    let status: serde_json::Value = serde_json::from_str(&status).unwrap();
    let c = viewer.counters();
    assert_eq!(
        (c.refused, c.requests),
        (refusals.len() as u64 + 2, 1),
        "{c:?}"
    );
    assert_eq!(status["counters"]["refused"], c.refused);
}

#[test]
fn a_camera_path_round_trips_through_nerfstudio_json() {
    let dir = common::TempDir::new("camera-path");
    let k = Intrinsics::from_fov_x(96, 64, 0.8);
    let cameras: Vec<Camera> = (0..5)
        .map(|i| {
            let a = i as f32 * 0.7;
            Camera::look_at(
                k,
                glam::Vec3::new(3.0 * a.cos(), 3.0 * a.sin(), 1.0 + 0.1 * i as f32),
                glam::Vec3::ZERO,
                glam::Vec3::Z,
            )
        })
        .collect();
    let file = dir.path().join("camera_path.json");
    run::write_camera_path(&file, &cameras, 24.0).unwrap();
    let back = run::read_camera_path(&file).unwrap();
    assert_eq!(back.fps, 24.0);
    assert_eq!(back.cameras.len(), cameras.len());
    for (a, b) in cameras.iter().zip(&back.cameras) {
        let worst = (a.c2w - b.c2w)
            .abs()
            .to_cols_array()
            .into_iter()
            .fold(0.0, f32::max);
        assert!(worst < 1e-6, "c2w off by {worst}");
        let (ka, kb) = (a.intrinsics, b.intrinsics);
        assert_eq!((ka.width, ka.height), (kb.width, kb.height));
        for (x, y) in [
            (ka.fx, kb.fx),
            (ka.fy, kb.fy),
            (ka.cx, kb.cx),
            (ka.cy, kb.cy),
        ] {
            assert!((x - y).abs() < 1e-3, "{ka:?} vs {kb:?}");
        }
    }
    // Written again, the same file.
    let again = dir.path().join("again.json");
    run::write_camera_path(&again, &back.cameras, back.fps).unwrap();
    let (a, b) = (
        std::fs::read_to_string(&file).unwrap(),
        std::fs::read_to_string(&again).unwrap(),
    );
    let (a, b): (serde_json::Value, serde_json::Value) = (
        serde_json::from_str(&a).unwrap(),
        serde_json::from_str(&b).unwrap(),
    );
    assert_eq!(a["render_width"], b["render_width"]);
    assert_eq!(a["camera_path"].as_array().unwrap().len(), 5);
    // A broken entry is named.
    let mut broken = a.clone();
    broken["camera_path"][3]["fov"] = serde_json::Value::Null;
    std::fs::write(&file, broken.to_string()).unwrap();
    let e = run::read_camera_path(&file).unwrap_err().to_string();
    assert!(
        e.contains("camera_path[3].fov") && e.contains("camera_path.json"),
        "{e}"
    );
}
