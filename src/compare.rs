//! Comparing a kernel's output with its oracle's.

/// How far `got` is from `want`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    /// Largest absolute difference.
    pub max_abs: f64,
    /// `max_abs` relative to the oracle's magnitude (its largest absolute value).
    pub max_rel: f64,
    /// Index of the element with the largest absolute difference.
    pub worst: usize,
    /// The kernel's value there.
    pub worst_got: f64,
    /// The oracle's value there.
    pub worst_want: f64,
    /// Elements compared.
    pub len: usize,
    /// Whether any non-finite value appeared where the oracle is finite.
    pub non_finite: bool,
}

impl ErrorStats {
    /// Whether the error is within `rel` of the oracle's magnitude, or within
    /// `abs` absolutely (for outputs that are all near zero).
    pub fn within(&self, abs: f64, rel: f64) -> bool {
        !self.non_finite && (self.max_rel <= rel || self.max_abs <= abs)
    }
}

impl std::fmt::Display for ErrorStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "max abs {:.3e}, max rel {:.3e} over {} elements (worst [{}]: got {}, want {})",
            self.max_abs, self.max_rel, self.len, self.worst, self.worst_got, self.worst_want
        )
    }
}

/// Compares element by element; the slices must have equal lengths.
pub fn compare(got: &[f32], want: &[f32]) -> ErrorStats {
    assert_eq!(got.len(), want.len(), "compare: lengths differ");
    let mut stats = ErrorStats {
        max_abs: 0.0,
        max_rel: 0.0,
        worst: 0,
        worst_got: got.first().copied().unwrap_or(0.0) as f64,
        worst_want: want.first().copied().unwrap_or(0.0) as f64,
        len: got.len(),
        non_finite: false,
    };
    let mut magnitude = 0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let (g, w) = (g as f64, w as f64);
        magnitude = magnitude.max(w.abs());
        if !g.is_finite() && w.is_finite() {
            stats.non_finite = true;
            stats.worst = i;
            stats.worst_got = g;
            stats.worst_want = w;
            continue;
        }
        let d = (g - w).abs();
        if d > stats.max_abs {
            stats.max_abs = d;
            stats.worst = i;
            stats.worst_got = g;
            stats.worst_want = w;
        }
    }
    stats.max_rel = if magnitude > 0.0 {
        stats.max_abs / magnitude
    } else if stats.max_abs > 0.0 {
        f64::INFINITY
    } else {
        0.0
    };
    stats
}

/// Panics with the worst element unless `got` is within tolerance of `want`.
#[track_caller]
pub fn assert_close(what: &str, got: &[f32], want: &[f32], abs: f64, rel: f64) {
    let s = compare(got, want);
    assert!(
        s.within(abs, rel),
        "{what}: {s} exceeds tolerance (abs {abs:e}, rel {rel:e})"
    );
}
