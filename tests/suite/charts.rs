//! The charts `vknerf-bench quality` draws (no device needed).

use vknerf::bench::charts::{series_rgb, stage_chart, Bar};

/// A stacked bar's segments are drawn to scale, in the stage's colour, and
/// every bar carries its label and its total: one bar of 100 ms then 300 ms
/// and a second bar of 50 ms of the first stage cover twice as many pixels
/// in the second stage's colour as in the first, no other stage's colour
/// appears, and the SVG names both bars and their totals.
#[test]
fn stage_chart_draws_segments_to_scale_with_their_labels() {
    let dir = std::env::temp_dir().join(format!("vknerf-charts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bars = [
        Bar {
            label: "small T=2^15".into(),
            segments: vec![("a".into(), 100.0), ("b".into(), 300.0)],
        },
        Bar {
            label: "large".into(),
            segments: vec![("a".into(), 50.0)],
        },
    ];
    let (png, svg) = stage_chart(&dir.join("stages"), "test", &bars).unwrap();
    let img = image::open(&png).unwrap().to_rgb8();
    let count = |(r, g, b): (u8, u8, u8)| img.pixels().filter(|p| p.0 == [r, g, b]).count();
    let (a, b, unused) = (
        count(series_rgb(0)),
        count(series_rgb(1)),
        count(series_rgb(2)),
    );
    assert_eq!(unused, 0, "a third stage's colour was drawn");
    // Heights: a = 150 ms over two bars, b = 300 ms over one, both bars as
    // wide. The legend swatches (one each) and rounding to whole pixels are
    // small beside them, so b / a is close to 2 (2.008 measured).
    let ratio = b as f64 / a as f64;
    assert!(
        a > 1000 && (1.8..2.05).contains(&ratio),
        "a {a} b {b}: {ratio}"
    );
    let text = std::fs::read_to_string(&svg).unwrap();
    for word in ["small", "T=2^15", "400 ms", "large", "50 ms"] {
        assert!(text.contains(word), "{word} missing from the SVG");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
