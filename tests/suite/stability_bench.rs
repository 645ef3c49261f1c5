//! `vknerf-bench stability` end to end, cheaply: one axis, one setting, a
//! 2-second budget, the generated scene at 16 px, and a lego folder that does
//! not exist: the generated cell is trained by the recorded command (its
//! children under validation) and scored, the lego cell fails with the
//! loader's message and keeps its row, and the outputs are written and
//! re-rendered from the JSON.

use std::process::Command;

use crate::common;

use common::TempDir;
use vknerf::bench::stability::{Scene, StabilityReport};

#[test]
fn the_stability_bench_runs_its_cells_and_keeps_failures() {
    let dir = TempDir::new("stability-bench");
    let (out, work) = (dir.path().join("out"), dir.path().join("work"));
    let missing = dir.path().join("no-lego");
    let o = Command::new(env!("CARGO_BIN_EXE_vknerf-bench"))
        .args([
            "stability",
            "--seconds",
            "2",
            "--size",
            "16",
            "--axes",
            "views",
        ])
        .args(["--filter", "4", "--scenes", "lego,generated", "--lego"])
        .arg(&missing)
        .arg("--out")
        .arg(&out)
        .arg("--work")
        .arg(&work)
        .env("VKNERF_VALIDATION", "1")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{text}");
    let json = out.join("stability.json");
    let report =
        StabilityReport::from_json(&json, &std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report.cells.len(), 2, "{text}");
    let lego = &report.cells[0];
    assert_eq!(lego.cell.scene, Scene::Lego);
    let err = lego.error.as_deref().expect("the lego cell fails");
    common::assert_contains(err, &["no-lego"]);
    let g = &report.cells[1];
    assert_eq!(
        (g.cell.scene, g.cell.setting.as_str()),
        (Scene::Generated, "4")
    );
    assert!(g.error.is_none(), "{:?}\n{text}", g.error);
    let psnr = g.psnr.unwrap();
    assert!(psnr.is_finite() && psnr > 5.0, "PSNR {psnr}");
    assert!(g.steps.unwrap() >= 1);
    assert!(g.command.contains("--train-views 4") && g.command.contains("--seconds 2"));
    assert!(g.generate.as_deref().unwrap().contains("--size 16"));
    // The child's own record: the same figure, no validation message.
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(work.join("runs/generated/train_views_4/metrics.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(m["psnr"].as_f64(), Some(psnr));
    assert_eq!(m["train_views"].as_u64(), Some(4));
    assert_eq!(m["validation_messages"]["count"].as_u64(), Some(0), "{m}");
    let md = std::fs::read_to_string(out.join("stability.md")).unwrap();
    common::assert_contains(&md, &["## lego", "## generated", "failed:", &g.command]);
    let png = std::fs::read(out.join("stability.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    // Re-rendered from the JSON alone: the same markdown.
    let again = dir.path().join("again");
    let o = Command::new(env!("CARGO_BIN_EXE_vknerf-bench"))
        .args(["stability", "--markdown-only"])
        .arg(&json)
        .arg("--out")
        .arg(&again)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read_to_string(again.join("stability.md")).unwrap(),
        md
    );
}
