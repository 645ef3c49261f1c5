//! What the page sends and what it gets back: the camera it asks to see
//! ([`ViewRequest`], checked before it reaches the render thread), the
//! training cameras and scene it is told about ([`SceneJson`]), and the
//! progressive levels.

use glam::Mat4;
use serde::{Deserialize, Serialize};

use crate::data::{Camera, Intrinsics};
use crate::nerf::scene::SceneInfo;

/// The largest side, in pixels, a view may ask for.
pub const MAX_SIDE: u32 = 2048;

/// The most pixels a view may ask for (1920 x 1080).
pub const MAX_PIXELS: u64 = 1920 * 1080;

/// The progressive levels, coarsest first: a view renders at 1/8, 1/4, 1/2
/// and then full resolution (each side divided by the level, at least one
/// pixel).
pub const LEVELS: [u32; 4] = [8, 4, 2, 1];

/// What a view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Output {
    /// The rendered colour over the scene's background.
    #[default]
    Rgb,
    /// The expected depth, coloured (viridis, near bright), background white.
    Depth,
}

/// A camera the page asks to see (`POST /api/camera`), as JSON:
/// `{"c2w": [16 numbers, row-major camera-to-world, OpenGL axes],
/// "fov_y": vertical field of view in degrees, "width": px, "height": px,
/// "output": "rgb" | "depth", "progressive": true | false}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewRequest {
    /// Camera-to-world, 16 numbers row-major (the last row `0 0 0 1`).
    pub c2w: Vec<f64>,
    /// Vertical field of view, degrees.
    pub fov_y: f64,
    /// Full-resolution width, pixels.
    pub width: u32,
    /// Full-resolution height, pixels.
    pub height: u32,
    /// Colour or depth.
    #[serde(default)]
    pub output: Output,
    /// Render the coarse levels first (the default); `false` renders the
    /// full resolution only (the page's refresh of an unchanged camera
    /// while the model trains).
    #[serde(default = "yes")]
    pub progressive: bool,
}

fn yes() -> bool {
    true
}

impl ViewRequest {
    /// Parses and checks a request body; the error says what is wrong (bad
    /// JSON, a missing or unknown field, a non-finite number, a size of
    /// zero or above [`MAX_SIDE`] / [`MAX_PIXELS`], a field of view outside
    /// (0, 179) degrees, a matrix whose rotation is not orthonormal).
    pub fn parse(body: &[u8]) -> Result<Self, String> {
        let value: serde_json::Value =
            serde_json::from_slice(body).map_err(|e| format!("camera request: bad JSON: {e}"))?;
        // JSON has no NaN: JavaScript's JSON.stringify writes NaN and the
        // infinities as null. Name the field rather than the type mismatch.
        if let Some(i) = value["c2w"]
            .as_array()
            .and_then(|a| a.iter().position(|v| v.is_null()))
        {
            return Err(format!(
                "camera request: c2w[{i}] is null, not a number (JSON.stringify writes NaN and \
                 infinities as null); every number must be finite"
            ));
        }
        if value["fov_y"].is_null() && value.get("fov_y").is_some() {
            return Err(
                "camera request: fov_y is null, not a number (NaN or an infinity?)".to_string(),
            );
        }
        let req: ViewRequest =
            serde_json::from_value(value).map_err(|e| format!("camera request: bad JSON: {e}"))?;
        req.check()?;
        Ok(req)
    }

    /// Checks a parsed request (see [`ViewRequest::parse`]).
    pub fn check(&self) -> Result<(), String> {
        if self.c2w.len() != 16 {
            return Err(format!(
                "camera request: c2w has {} numbers; it takes 16 (a 4x4 matrix, row-major)",
                self.c2w.len()
            ));
        }
        if let Some(i) = self.c2w.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "camera request: c2w[{i}] is {}; every number must be finite",
                self.c2w[i]
            ));
        }
        if !(self.fov_y.is_finite() && self.fov_y > 0.0 && self.fov_y < 179.0) {
            return Err(format!(
                "camera request: fov_y is {}; it takes degrees in (0, 179)",
                self.fov_y
            ));
        }
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "camera request: {}x{} pixels; both sides must be at least 1",
                self.width, self.height
            ));
        }
        let pixels = self.width as u64 * self.height as u64;
        if self.width > MAX_SIDE || self.height > MAX_SIDE || pixels > MAX_PIXELS {
            return Err(format!(
                "camera request: {}x{} pixels is above the cap ({MAX_SIDE} px a side, \
                 {MAX_PIXELS} pixels in all); ask for a smaller resolution",
                self.width, self.height
            ));
        }
        // The rotation's columns must be unit length and orthogonal: the
        // renderer takes them as the camera's axes.
        let m = self.matrix();
        let axes = [
            m.x_axis.truncate(),
            m.y_axis.truncate(),
            m.z_axis.truncate(),
        ];
        let worst = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| {
                let want = if i == j { 1.0 } else { 0.0 };
                (axes[i].dot(axes[j]) - want).abs()
            })
            .fold(0.0f32, f32::max);
        if worst > 1e-3 {
            return Err(format!(
                "camera request: the rotation of c2w is not orthonormal (worst dot product \
                 off by {worst:.2e}); send a rigid camera-to-world"
            ));
        }
        Ok(())
    }

    /// The camera-to-world matrix.
    pub fn matrix(&self) -> Mat4 {
        let v: Vec<f32> = self.c2w.iter().map(|&x| x as f32).collect();
        Mat4::from_cols_slice(&v).transpose()
    }

    /// The camera at progressive level `level` (each side divided by it, at
    /// least 1 pixel): a centred pinhole with the request's vertical field
    /// of view.
    pub fn camera(&self, level: u32) -> Camera {
        let (w, h) = level_size(self.width, self.height, level);
        let intrinsics = Intrinsics::from_fov_y(w, h, self.fov_y.to_radians() as f32);
        Camera::new(intrinsics, self.matrix())
    }

    /// The request for `camera` (its vertical field of view from `fy`).
    pub fn of_camera(camera: &Camera, output: Output) -> Self {
        let k = camera.intrinsics;
        ViewRequest {
            c2w: camera
                .transform_rows()
                .iter()
                .flatten()
                .map(|&v| v as f64)
                .collect(),
            fov_y: k.fov_y().to_degrees(),
            width: k.width,
            height: k.height,
            output,
            progressive: true,
        }
    }
}

/// The size of a `width` x `height` view at progressive level `level`.
pub fn level_size(width: u32, height: u32, level: u32) -> (u32, u32) {
    let level = level.max(1);
    ((width / level).max(1), (height / level).max(1))
}

/// One training camera as the page draws it.
#[derive(Debug, Clone, Serialize)]
pub struct CameraJson {
    /// Camera-to-world, 16 numbers row-major.
    pub c2w: Vec<f64>,
    /// Vertical field of view, degrees.
    pub fov_y: f64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

/// What `GET /api/scene` answers: the training cameras (the page starts at
/// the first), the scene box, the background and the caps.
#[derive(Debug, Clone, Serialize)]
pub struct SceneJson {
    /// `train` (a run in progress) or `view` (a checkpoint).
    pub mode: &'static str,
    /// The model's preset.
    pub preset: String,
    /// The training cameras.
    pub cameras: Vec<CameraJson>,
    /// The scene box, `[min, max]`.
    pub aabb: [[f32; 3]; 2],
    /// The background colour.
    pub background: [f32; 3],
    /// [`MAX_SIDE`].
    pub max_side: u32,
    /// [`MAX_PIXELS`].
    pub max_pixels: u64,
    /// [`LEVELS`].
    pub levels: [u32; 4],
}

impl SceneJson {
    /// The page's description of `scene`.
    pub fn of(scene: &SceneInfo, preset: &str, training: bool) -> Self {
        let cameras = scene
            .cameras()
            .iter()
            .map(|c| {
                let r = ViewRequest::of_camera(c, Output::Rgb);
                CameraJson {
                    c2w: r.c2w,
                    fov_y: r.fov_y,
                    width: r.width,
                    height: r.height,
                }
            })
            .collect();
        SceneJson {
            mode: if training { "train" } else { "view" },
            preset: preset.to_string(),
            cameras,
            aabb: scene.aabb,
            background: scene.background,
            max_side: MAX_SIDE,
            max_pixels: MAX_PIXELS,
            levels: LEVELS,
        }
    }
}

/// A button on the page (`POST /api/control`, `{"action": "pause" |
/// "resume" | "checkpoint"}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// Stop stepping (renders are still served).
    Pause,
    /// Step again.
    Resume,
    /// Write the checkpoint now.
    Checkpoint,
}

/// The body of `POST /api/control`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlRequest {
    /// The button.
    pub action: Action,
}

impl ControlRequest {
    /// Parses a body; the error says what is wrong.
    pub fn parse(body: &[u8]) -> Result<Self, String> {
        serde_json::from_slice(body).map_err(|e| {
            format!("control request: {e}; send {{\"action\": \"pause\" | \"resume\" | \"checkpoint\"}}")
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> serde_json::Value {
        serde_json::json!({
            "c2w": [1, 0, 0, 0.5, 0, 1, 0, 0, 0, 0, 1, 3, 0, 0, 0, 1],
            "fov_y": 40.0, "width": 64, "height": 48
        })
    }

    #[test]
    fn a_good_request_parses_and_round_trips_through_a_camera() {
        let r = ViewRequest::parse(good().to_string().as_bytes()).unwrap();
        assert_eq!(r.output, Output::Rgb);
        let cam = r.camera(1);
        assert_eq!(cam.origin(), glam::Vec3::new(0.5, 0.0, 3.0));
        assert_eq!((cam.intrinsics.width, cam.intrinsics.height), (64, 48));
        let back = ViewRequest::of_camera(&cam, Output::Rgb);
        assert!((back.fov_y - 40.0).abs() < 1e-4, "{}", back.fov_y);
        assert_eq!(back.c2w, r.c2w);
        assert_eq!(r.camera(8).intrinsics.width, 8);
        assert_eq!(level_size(5, 3, 8), (1, 1));
    }

    #[test]
    fn bad_requests_are_refused_with_the_reason() {
        let cases: [(&str, serde_json::Value); 5] = [
            ("fov_y", serde_json::json!({"fov_y": 0.0})),
            ("cap", serde_json::json!({"width": 4096})),
            ("at least 1", serde_json::json!({"height": 0})),
            ("takes 16", serde_json::json!({"c2w": [1, 2, 3]})),
            (
                "orthonormal",
                serde_json::json!({"c2w": [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}),
            ),
        ];
        for (want, patch) in cases {
            let mut v = good();
            for (k, x) in patch.as_object().unwrap() {
                v[k] = x.clone();
            }
            let e = ViewRequest::parse(v.to_string().as_bytes()).unwrap_err();
            assert!(e.contains(want), "'{want}' not in '{e}'");
        }
        let e = ViewRequest::parse(b"{\"c2w\": [NaN]}").unwrap_err();
        assert!(e.contains("bad JSON"), "{e}");
        let mut v = good();
        v["c2w"][3] = serde_json::Value::Null;
        let e = ViewRequest::parse(v.to_string().as_bytes()).unwrap_err();
        assert!(e.contains("c2w[3] is null"), "{e}");
    }
}
