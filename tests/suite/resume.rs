//! Kill and resume (issue 22, item 3): `vknerf train` as a child process,
//! killed with SIGKILL during training, inside a checkpoint write (between
//! keeping the previous checkpoint and renaming the new one; what a kill
//! while the temporary file is half written would leave is checked on disk
//! during that write) and before the held-out evaluation, each time
//! followed by `vknerf train --resume`; the checkpoint always loads, at most
//! one checkpoint interval of steps is lost, and the last run finishes at the
//! step count asked for. And a corrupt latest checkpoint is refused with a
//! clear error, the previous good one used.
//!
//! The kills land by the fault-injection switches of docs/reliability.md
//! (`VKNERF_FAULT_SLOW_CHECKPOINT_MS`, `VKNERF_FAULT_PAUSE_BEFORE_EVAL_MS`)
//! and by watching the output folder, never by sleeping and hoping. The CLI
//! has no preset as small as the tests' tiny model, so the first checkpoint
//! (step 0) is written in-process and every child resumes it; each child
//! writes a checkpoint after every step (`--checkpoint-every 0.001`), so one
//! interval is one step. Each child compiles its kernels (lavapipe caches
//! no compiled pipelines), most of this test's time.

use crate::common;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use vknerf::nerf::checkpoint::{previous_path, Checkpoint, Tensor};
use vknerf::nerf::trainer::Trainer;

/// Steps the run asks for in total.
const STEPS: u32 = 30;

/// A running `vknerf train --resume`: the child, its stdout lines as they
/// come, and its stderr once it exits.
struct Run {
    child: Child,
    lines: mpsc::Receiver<String>,
    stdout: Vec<String>,
    stderr: std::thread::JoinHandle<String>,
}

impl Run {
    /// Starts `vknerf train --resume --steps STEPS` on `scene` into `out`
    /// with the environment `env`.
    fn start(scene: &Path, out: &Path, env: &[(&str, &str)]) -> Run {
        let mut c = Command::new(env!("CARGO_BIN_EXE_vknerf"));
        c.args(["train", "--resume", "--steps", &STEPS.to_string()])
            .args(["--checkpoint-every", "0.001", "--log-every", "0.001"])
            .arg("--data")
            .arg(scene)
            .arg("--out")
            .arg(out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        for (k, v) in env {
            c.env(k, v);
        }
        let mut child = c.spawn().unwrap();
        let (tx, lines) = mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut err = child.stderr.take().unwrap();
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err.read_to_string(&mut s);
            s
        });
        Run {
            child,
            lines,
            stdout: Vec::new(),
            stderr,
        }
    }

    /// Polls `ready` every 2 ms until it holds (panics after 300 s, the
    /// kernels' compile with a cold shader cache included, or when the
    /// child exits first, with its output).
    fn wait_for(&mut self, what: &str, mut ready: impl FnMut(&[String]) -> bool) {
        let start = Instant::now();
        loop {
            self.stdout.extend(self.lines.try_iter());
            if ready(&self.stdout) {
                return;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                self.stdout.extend(self.lines.try_iter());
                if ready(&self.stdout) {
                    return;
                }
                panic!(
                    "vknerf train exited ({status}) before {what}:\n{}",
                    self.stdout.join("\n")
                );
            }
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "timed out waiting for {what}"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// SIGKILLs the child and returns its stdout and stderr.
    fn kill(mut self) -> String {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
        self.collect()
    }

    /// Ends a child left running by a failed check.
    fn kill_if_running(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    /// Waits for the child to exit successfully; returns its output.
    fn finish(mut self) -> String {
        let status = self.child.wait().unwrap();
        let text = self.collect();
        assert!(status.success(), "vknerf train failed ({status}):\n{text}");
        text
    }

    fn collect(mut self) -> String {
        let stderr = std::mem::replace(&mut self.stderr, std::thread::spawn(String::new))
            .join()
            .unwrap();
        // The reader thread ends with the child's stdout.
        while let Ok(l) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.stdout.push(l);
        }
        std::mem::take(&mut self.stdout).join("\n") + "\n" + &stderr
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        self.kill_if_running();
    }
}

/// The steps of `out/train_log.csv`'s rows (after its header).
fn logged_steps(out: &Path) -> Vec<u32> {
    let text = std::fs::read_to_string(out.join("train_log.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1)?.parse().ok())
        .collect()
}

/// The checkpoint a resume would start from, and the file it came from.
fn resumable(out: &Path) -> (Checkpoint, PathBuf) {
    Checkpoint::load_or_previous(&out.join("checkpoint.safetensors"))
        .unwrap_or_else(|e| panic!("no loadable checkpoint after the kill: {e}"))
}

#[test]
fn killed_anywhere_resumes_and_finishes() {
    let dir = common::TempDir::new("resume");
    let scene = dir.path().join("scene");
    let out = dir.path().join("out");
    let train = common::generated_train(&scene, 8, 16, 5);
    let ckpt = out.join("checkpoint.safetensors");
    {
        let ctx = common::context();
        {
            let trainer = Trainer::new(&ctx, &train, &common::tiny_config(), 3).unwrap();
            trainer.checkpoint().unwrap().save(&ckpt).unwrap();
        }
        common::finish(ctx);
    }

    // 1. During training: killed once the log shows step 8 or later; the
    // step written before the last logged one survives.
    let mut run = Run::start(&scene, &out, &[]);
    run.wait_for("step 8 in the log", |_| {
        logged_steps(&out).last().is_some_and(|&s| s >= 8)
    });
    run.kill();
    let logged = *logged_steps(&out).last().unwrap();
    let (ck, from1) = resumable(&out);
    assert!(
        ck.step + 1 >= logged as u64 && ck.step <= logged as u64,
        "killed after logging step {logged}, the checkpoint holds step {}",
        ck.step
    );

    // 2. Inside a checkpoint write. The files a kill would leave are those
    // on disk at the instant: while the temporary file is half written the
    // checkpoint before it loads; the kill lands between keeping the
    // previous checkpoint and renaming the new one into place, where the
    // latest is missing and the previous one loads.
    let slow = [("VKNERF_FAULT_SLOW_CHECKPOINT_MS", "1500")];
    let before = ck.step;
    let mut run = Run::start(&scene, &out, &slow);
    let tmp = out.join(format!(".checkpoint.safetensors.tmp{}", run.pid()));
    run.wait_for("the temporary checkpoint file", |_| {
        std::fs::metadata(&tmp).is_ok_and(|m| m.len() > 0)
    });
    let partial = std::fs::metadata(&tmp).unwrap().len();
    let (ck, from) = resumable(&out);
    assert_eq!((ck.step, &from), (before, &from1));
    let whole = std::fs::metadata(&from).unwrap().len();
    assert!(
        partial < whole,
        "{partial} of {whole} bytes: not inside the write"
    );
    assert!(
        Checkpoint::load(&tmp).is_err(),
        "the half-written file loads"
    );
    // (Where kill 1 left the latest missing, there is no previous one to
    // keep and this lands in the write instead; the checks hold either way.)
    run.wait_for("the latest checkpoint renamed to the previous one", |_| {
        !ckpt.exists() && previous_path(&ckpt).exists()
    });
    let text = run.kill();
    assert!(!ckpt.exists(), "{text}");
    let (ck, from) = resumable(&out);
    assert_eq!((ck.step, from), (before, previous_path(&ckpt)), "{text}");

    // 3. Before the held-out evaluation: the final checkpoint is whole; the
    // run started from the previous checkpoint and said so, and removed the
    // half-written file of kill 2.
    let mut run = Run::start(
        &scene,
        &out,
        &[("VKNERF_FAULT_PAUSE_BEFORE_EVAL_MS", "60000")],
    );
    let done = format!("{STEPS} steps in");
    run.wait_for("the end of training", |lines| {
        lines.iter().any(|l| l.starts_with(&done))
    });
    let text = run.kill();
    assert!(!tmp.exists(), "stale temporary file {} kept", tmp.display());
    common::assert_contains(
        &text,
        &[
            "checkpoint.safetensors: No such file",
            "using the previous checkpoint",
            &format!("resuming from {}", previous_path(&ckpt).display()),
        ],
    );
    let (ck, from) = resumable(&out);
    assert_eq!((ck.step, from), (STEPS as u64, ckpt.clone()), "{text}");

    // 4. Resumed once more with a corrupt latest checkpoint: refused, the
    // previous one (also at the last step) used; nothing left to train, the
    // evaluation runs and the run finishes.
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let n = bytes.len();
    bytes[n - 10] ^= 0x5a;
    std::fs::write(&ckpt, &bytes).unwrap();
    let text = Run::start(&scene, &out, &[]).finish();
    common::assert_contains(
        &text,
        &[
            "corrupt checkpoint: field __metadata__.checksum",
            "using the previous checkpoint",
            &done,
            "held-out PSNR",
        ],
    );
    assert_eq!(resumable(&out).0.step, STEPS as u64);
    assert!(out.join("metrics.json").exists());
    // The log continued over all four runs: one header, the last row at the
    // last step.
    let log = std::fs::read_to_string(out.join("train_log.csv")).unwrap();
    assert_eq!(log.matches("seconds,step").count(), 1, "{log}");
    assert_eq!(logged_steps(&out).last(), Some(&STEPS), "{log}");
}

/// A small checkpoint built by hand (no device): `step` and two tensors.
fn small(step: u64) -> Checkpoint {
    let mut ck = Checkpoint {
        config: common::tiny_config(),
        step,
        metadata: [("seed".to_string(), "7".to_string())].into(),
        tensors: Default::default(),
    };
    ck.tensors.insert(
        "a".into(),
        Tensor::new(
            vec![3, 5],
            (0..15).map(|i| i as f32 * 0.5 + step as f32).collect(),
        ),
    );
    ck.tensors
        .insert("b".into(), Tensor::new(vec![7], vec![-1.25; 7]));
    ck
}

#[test]
fn corrupt_latest_is_refused_and_the_previous_used() {
    let dir = common::TempDir::new("corrupt");
    let path = dir.path().join("checkpoint.safetensors");
    small(1).save_keeping_previous(&path).unwrap();
    assert!(!previous_path(&path).exists(), "nothing to keep yet");
    small(2).save_keeping_previous(&path).unwrap();
    assert_eq!(Checkpoint::load(&previous_path(&path)).unwrap(), small(1));
    assert_eq!(Checkpoint::load(&path).unwrap(), small(2));
    let good = std::fs::read(&path).unwrap();

    // A flipped data byte, and a digit of the step in the header: each is
    // refused, naming the file and the checksum, and the previous one used.
    let head = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8_lossy(&good[8..head]).into_owned();
    // The digit after `"step":"`.
    let step_at = 8 + header.find("\"step\":\"2\"").unwrap() + 8;
    for at in [good.len() - 3, step_at] {
        let mut bad = good.clone();
        bad[at] ^= if at == step_at { b'2' ^ b'7' } else { 0x40 };
        std::fs::write(&path, &bad).unwrap();
        let err = Checkpoint::load(&path).unwrap_err().to_string();
        common::assert_contains(
            &err,
            &[
                &path.display().to_string(),
                "corrupt checkpoint: field __metadata__.checksum is crc32:",
            ],
        );
        let (ck, from) = Checkpoint::load_or_previous(&path).unwrap();
        assert_eq!((ck, from), (small(1), previous_path(&path)));
    }

    // Saving over a corrupt latest keeps the good previous one.
    small(3).save_keeping_previous(&path).unwrap();
    assert_eq!(Checkpoint::load(&previous_path(&path)).unwrap(), small(1));
    assert_eq!(Checkpoint::load(&path).unwrap(), small(3));

    // Both unusable: the error names both.
    std::fs::write(&path, b"junk").unwrap();
    std::fs::write(previous_path(&path), &good[..good.len() / 2]).unwrap();
    let err = Checkpoint::load_or_previous(&path).unwrap_err().to_string();
    common::assert_contains(
        &err,
        &[
            "no usable checkpoint",
            &path.display().to_string(),
            &previous_path(&path).display().to_string(),
        ],
    );
}

#[test]
fn checkpoints_without_a_checksum_still_load() {
    // A checkpoint as vknerf wrote it before the checksum: the same header
    // without the field.
    let dir = common::TempDir::new("old");
    let bytes = small(4).to_bytes().unwrap();
    let head = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..head]).unwrap();
    let meta = header["__metadata__"].as_object_mut().unwrap();
    assert!(meta.remove("checksum").is_some(), "{meta:?}");
    let mut json = serde_json::to_vec(&header).unwrap();
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let mut old = (json.len() as u64).to_le_bytes().to_vec();
    old.extend_from_slice(&json);
    old.extend_from_slice(&bytes[head..]);
    let path = dir.path().join("old.safetensors");
    std::fs::write(&path, &old).unwrap();
    assert_eq!(Checkpoint::load(&path).unwrap(), small(4));
    Checkpoint::verify_file(&path).unwrap();
}
