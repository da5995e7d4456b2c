//! The camera rig: intrinsics, extrinsics and the image transform from sensor image to network
//! input. A rig is data: [`Rig::nuscenes_like`] is the default, [`Rig::from_file`] reads a JSON
//! rig file that replaces it (format below and in `quadbev-host/rigs/nuscenes_like.json`).
//!
//! # Frames and pixel conventions
//!
//! - Ego frame: x forward, y left, z up, metres, origin on the ground (nuScenes: rear axle).
//! - Camera frame: x right, y down, z forward (OpenCV). `rotation` maps camera to ego
//!   (`p_ego = rotation * p_cam + translation`), row-major; `translation` is the camera centre in
//!   the ego frame.
//! - Pixel coordinates are continuous: an image of width `W` spans `[0, W)`, pixel column `i`
//!   covers `[i, i + 1)` and its centre is at `i + 0.5`. Intrinsics (`fx, fy, cx, cy`) are in
//!   sensor-image pixels in that convention, so `cx = W / 2` is the exact image centre. With this
//!   convention resizing is an exact scaling of coordinates.
//! - Image transform (BEVDet's test-time transform): the sensor image is resized by `resize`
//!   (to `round(sensor_w * resize) x round(sensor_h * resize)`), then the window
//!   `[crop_x, crop_x + out_w) x [crop_y, crop_y + out_h)` is cut out; so a sensor pixel
//!   coordinate `u` becomes `u * resize - crop_x` in the network input.
//!
//! # Rig file (JSON)
//!
//! ```json
//! {
//!   "transform": { "sensor_w": 1600, "sensor_h": 900, "resize": 0.44,
//!                  "crop_x": 0, "crop_y": 140, "out_w": 704, "out_h": 256 },
//!   "cameras": [
//!     { "name": "CAM_FRONT", "fx": 1266.4, "fy": 1266.4, "cx": 800.0, "cy": 450.0,
//!       "rotation": [[0, 0, 1], [-1, 0, 0], [0, -1, 0]],
//!       "translation": [1.70, 0.016, 1.51] }
//!   ]
//! }
//! ```
//!
//! Instead of `rotation` a camera may give `quaternion: [w, x, y, z]` (camera -> ego, as in
//! nuScenes' `calibrated_sensor.rotation`); exactly one of the two. Unknown fields are errors. A
//! rotation must be orthonormal with determinant +1 (to 1e-3), intrinsics positive and finite,
//! camera names unique and non-empty, and the crop window must lie inside the resized image.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// One camera: pinhole intrinsics in sensor pixels and its pose in the ego frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Camera name (e.g. `CAM_FRONT`).
    pub name: String,
    /// Focal length along x, sensor pixels.
    pub fx: f32,
    /// Focal length along y, sensor pixels.
    pub fy: f32,
    /// Principal point x, sensor pixels (continuous coordinates, see the module doc).
    pub cx: f32,
    /// Principal point y, sensor pixels.
    pub cy: f32,
    /// Camera -> ego rotation, row-major; camera axes x right, y down, z forward.
    pub rotation: [[f32; 3]; 3],
    /// Camera position in the ego frame, metres (ego: x forward, y left, z up).
    pub translation: [f32; 3],
}

/// Sensor image -> network input: resize, then crop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageTransform {
    /// Sensor image width, pixels.
    pub sensor_w: u32,
    /// Sensor image height, pixels.
    pub sensor_h: u32,
    /// Resize factor applied to the sensor image.
    pub resize: f32,
    /// Left edge of the crop window in the resized image.
    pub crop_x: u32,
    /// Top edge of the crop window in the resized image.
    pub crop_y: u32,
    /// Network input width.
    pub out_w: u32,
    /// Network input height.
    pub out_h: u32,
}

/// A camera rig: the cameras (in network input order) and the shared image transform.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// The cameras, in the order of the network's camera axis.
    pub cameras: Vec<Camera>,
    /// The image transform shared by all cameras.
    pub transform: ImageTransform,
}

/// Longest camera name, bytes.
pub const MAX_CAMERA_NAME: usize = 64;

/// nuScenes sensor size.
const NUSC_W: u32 = 1600;
const NUSC_H: u32 = 900;
/// nuScenes-like focal length (CAM_FRONT's is about 1266.4 px).
const NUSC_F: f32 = 1266.4;

/// The default rig's cameras: name, yaw (degrees, counter-clockwise from ego x), position.
/// Positions are rounded from nuScenes' calibrated sensors.
const NUSC_CAMERAS: [(&str, f32, [f32; 3]); 6] = [
    ("CAM_FRONT", 0.0, [1.70, 0.016, 1.51]),
    ("CAM_FRONT_RIGHT", -55.0, [1.55, -0.49, 1.50]),
    ("CAM_BACK_RIGHT", -110.0, [1.01, -0.48, 1.56]),
    ("CAM_BACK", 180.0, [0.03, 0.004, 1.58]),
    ("CAM_BACK_LEFT", 110.0, [1.04, 0.48, 1.59]),
    ("CAM_FRONT_LEFT", 55.0, [1.52, 0.49, 1.51]),
];

impl ImageTransform {
    /// Width of the resized sensor image, `round(sensor_w * resize)`.
    pub fn resized_w(&self) -> u32 {
        (self.sensor_w as f64 * self.resize as f64).round() as u32
    }

    /// Height of the resized sensor image, `round(sensor_h * resize)`.
    pub fn resized_h(&self) -> u32 {
        (self.sensor_h as f64 * self.resize as f64).round() as u32
    }

    /// Network-input pixel coordinates -> sensor pixel coordinates (continuous convention).
    pub fn input_to_sensor(&self, u: f32, v: f32) -> (f32, f32) {
        (
            (u + self.crop_x as f32) / self.resize,
            (v + self.crop_y as f32) / self.resize,
        )
    }

    /// Sensor pixel coordinates -> network-input pixel coordinates.
    pub fn sensor_to_input(&self, u: f32, v: f32) -> (f32, f32) {
        (
            u * self.resize - self.crop_x as f32,
            v * self.resize - self.crop_y as f32,
        )
    }

    /// Checks the transform: positive sizes, finite positive resize, sensor and resized image
    /// at most [`crate::limits::MAX_SENSOR_SIDE`] a side, output at most
    /// [`crate::limits::MAX_IMAGE_SIDE`], crop window inside the resized image.
    pub fn validate(&self) -> Result<()> {
        if self.sensor_w == 0 || self.sensor_h == 0 {
            return Err(Error::invalid(format!(
                "image transform: sensor size {}x{} must be positive",
                self.sensor_w, self.sensor_h
            )));
        }
        if self.out_w == 0 || self.out_h == 0 {
            return Err(Error::invalid(format!(
                "image transform: output size {}x{} must be positive",
                self.out_w, self.out_h
            )));
        }
        if !(self.resize.is_finite() && self.resize > 0.0) {
            return Err(Error::invalid(format!(
                "image transform: resize {} must be finite and positive",
                self.resize
            )));
        }
        let max = crate::limits::MAX_SENSOR_SIDE;
        if self.sensor_w > max || self.sensor_h > max {
            return Err(Error::invalid(format!(
                "image transform: sensor size {}x{} is above the limit of {max} pixels a side",
                self.sensor_w, self.sensor_h
            )));
        }
        // Computed in f64 before the cast to u32 saturates.
        let (rw, rh) = (
            (self.sensor_w as f64 * self.resize as f64).round(),
            (self.sensor_h as f64 * self.resize as f64).round(),
        );
        if rw > max as f64 || rh > max as f64 {
            return Err(Error::invalid(format!(
                "image transform: resize {} makes the {}x{} sensor image {rw}x{rh}, above the limit of {max} pixels a side",
                self.resize, self.sensor_w, self.sensor_h
            )));
        }
        let out_max = crate::limits::MAX_IMAGE_SIDE;
        if self.out_w as usize > out_max || self.out_h as usize > out_max {
            return Err(Error::invalid(format!(
                "image transform: output size {}x{} is above the limit of {out_max} pixels a side",
                self.out_w, self.out_h
            )));
        }
        let (rw, rh) = (self.resized_w() as u64, self.resized_h() as u64);
        if self.crop_x as u64 + self.out_w as u64 > rw
            || self.crop_y as u64 + self.out_h as u64 > rh
        {
            return Err(Error::invalid(format!(
                "image transform: crop window {}x{} at ({}, {}) does not fit the resized image {}x{}",
                self.out_w, self.out_h, self.crop_x, self.crop_y, rw, rh
            )));
        }
        Ok(())
    }
}

/// Row-major 3x3 matrix times vector.
pub(crate) fn mat_vec(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Transposed row-major 3x3 matrix times vector.
pub(crate) fn mat_t_vec(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

impl Camera {
    /// A level camera (no pitch or roll) looking along `yaw_deg` (counter-clockwise from ego x,
    /// so -55 is front-right) at `translation`.
    pub fn level(
        name: &str,
        fx: f32,
        fy: f32,
        cx: f32,
        cy: f32,
        yaw_deg: f32,
        translation: [f32; 3],
    ) -> Camera {
        Camera {
            name: name.to_string(),
            fx,
            fy,
            cx,
            cy,
            rotation: rotation_from_ypr(yaw_deg, 0.0, 0.0),
            translation,
        }
    }

    /// Camera-frame point -> ego frame.
    pub fn cam_to_ego(&self, p: [f32; 3]) -> [f32; 3] {
        let r = mat_vec(&self.rotation, p);
        [
            r[0] + self.translation[0],
            r[1] + self.translation[1],
            r[2] + self.translation[2],
        ]
    }

    /// Ego-frame point -> camera frame.
    pub fn ego_to_cam(&self, p: [f32; 3]) -> [f32; 3] {
        mat_t_vec(
            &self.rotation,
            [
                p[0] - self.translation[0],
                p[1] - self.translation[1],
                p[2] - self.translation[2],
            ],
        )
    }

    /// The camera-frame point at depth `z` (camera z) seen at sensor pixel `(u, v)`.
    pub fn unproject(&self, u: f32, v: f32, z: f32) -> [f32; 3] {
        [(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z]
    }

    /// Ego-frame point -> sensor pixel `(u, v)` and camera depth `z`; `None` if `z <= 0`.
    pub fn project(&self, p_ego: [f32; 3]) -> Option<(f32, f32, f32)> {
        let c = self.ego_to_cam(p_ego);
        if c[2] <= 0.0 {
            return None;
        }
        Some((
            self.fx * c[0] / c[2] + self.cx,
            self.fy * c[1] / c[2] + self.cy,
            c[2],
        ))
    }

    /// The ego-frame unit direction of the ray through sensor pixel `(u, v)`.
    pub fn ray_dir_ego(&self, u: f32, v: f32) -> [f32; 3] {
        let c = self.unproject(u, v, 1.0);
        let d = mat_vec(&self.rotation, c);
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    }

    fn validate(&self, index: usize) -> Result<()> {
        let who = format!("camera {index} ({:?})", self.name);
        if self.name.is_empty() {
            return Err(Error::invalid(format!("camera {index}: empty name")));
        }
        // Names become parts of file names (`scene --out`): no separators, no leading dot.
        if self.name.len() > MAX_CAMERA_NAME
            || self.name.starts_with('.')
            || !self
                .name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_-.".contains(&b))
        {
            return Err(Error::invalid(format!(
                "{who}: a camera name is 1..={MAX_CAMERA_NAME} characters of A-Z, a-z, 0-9, `_`, `-` and `.`, not starting with `.` (it names output files)"
            )));
        }
        for (what, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(format!(
                    "{who}: {what} = {v} must be finite and positive"
                )));
            }
        }
        for (what, v) in [
            ("cx", self.cx),
            ("cy", self.cy),
            ("translation[0]", self.translation[0]),
            ("translation[1]", self.translation[1]),
            ("translation[2]", self.translation[2]),
        ] {
            if !v.is_finite() {
                return Err(Error::invalid(format!("{who}: {what} = {v} is not finite")));
            }
        }
        check_rotation(&self.rotation).map_err(|m| Error::invalid(format!("{who}: {m}")))
    }
}

/// Camera -> ego rotation for a camera with the given yaw, pitch (down positive) and roll, in
/// degrees. Yaw 0, pitch 0, roll 0 looks along ego +x with image right = ego -y, image down =
/// ego -z.
pub fn rotation_from_ypr(yaw_deg: f32, pitch_deg: f32, roll_deg: f32) -> [[f32; 3]; 3] {
    let (y, p, r) = (
        (yaw_deg as f64).to_radians(),
        (pitch_deg as f64).to_radians(),
        (roll_deg as f64).to_radians(),
    );
    // Base: camera axes in a level, forward-looking ego orientation (columns: right, down, fwd).
    let base = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0f64]];
    // Roll about the camera's optical axis (camera z), then pitch down about camera x
    // (positive pitch tilts the optical axis towards the ground), both in camera coordinates.
    let (cr, sr) = (r.cos(), r.sin());
    let roll = [[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]];
    let (cp, sp) = (p.cos(), p.sin());
    let pitch = [[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]];
    let (cy, sy) = (y.cos(), y.sin());
    let yaw = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
    let m = mul3(&yaw, &mul3(&base, &mul3(&pitch, &roll)));
    let mut out = [[0.0f32; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = m[i][j] as f32;
        }
    }
    out
}

fn mul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// Rotation matrix of a unit quaternion `[w, x, y, z]` (normalized first).
fn rotation_from_quaternion(q: [f64; 4]) -> std::result::Result<[[f32; 3]; 3], String> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !(n.is_finite() && (n - 1.0).abs() < 1e-3) {
        return Err(format!("quaternion norm {n} is not 1 (to 1e-3)"));
    }
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    let m = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    Ok(m.map(|r| r.map(|v| v as f32)))
}

fn check_rotation(r: &[[f32; 3]; 3]) -> std::result::Result<(), String> {
    if r.iter().flatten().any(|v| !v.is_finite()) {
        return Err("rotation has a non-finite entry".into());
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[k][i] as f64 * r[k][j] as f64).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-3 {
                return Err(format!(
                    "rotation is not orthonormal (column {i} . column {j} = {dot:.5}, want {want})"
                ));
            }
        }
    }
    let det = r[0][0] as f64 * (r[1][1] as f64 * r[2][2] as f64 - r[1][2] as f64 * r[2][1] as f64)
        - r[0][1] as f64 * (r[1][0] as f64 * r[2][2] as f64 - r[1][2] as f64 * r[2][0] as f64)
        + r[0][2] as f64 * (r[1][0] as f64 * r[2][1] as f64 - r[1][1] as f64 * r[2][0] as f64);
    if (det - 1.0).abs() > 1e-3 {
        return Err(format!(
            "rotation determinant is {det:.5}, want +1 (a reflection?)"
        ));
    }
    Ok(())
}

/// The JSON form of a camera.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    name: String,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rotation: Option<[[f32; 3]; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    quaternion: Option<[f64; 4]>,
    translation: [f32; 3],
}

/// The JSON form of a rig.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    transform: ImageTransform,
    cameras: Vec<CameraFile>,
}

impl Rig {
    /// The default nuScenes-like rig at network input `out_w x out_h`.
    ///
    /// Six level cameras (front, front-right, back-right, back, back-left, front-left; yaw 0,
    /// -55, -110, 180, 110, 55 degrees) at about 1.5 m, 1600 x 900 sensors, `f = 1266.4` px,
    /// principal point at the sensor centre (800, 450).
    ///
    /// The transform keeps BEVDet's test-time field of view at any input size: `resize =
    /// out_w / 1600` (0.44 for 704 wide), the resized image is `round(900 * resize)` high and
    /// the top is cropped away, `crop_y = round(900 * resize) - out_h` (140 for 704 x 256; 35
    /// for 176 x 64), `crop_x = 0`. So `out_w x out_h` sees the same horizontal field of view
    /// and the same bottom part of the image as 704 x 256 does whenever `out_h / out_w` is
    /// 256 / 704. If `out_h` is taller than the resized image, the image is instead resized by
    /// `out_h / 900` and cropped symmetrically left and right.
    pub fn nuscenes_like(out_w: u32, out_h: u32) -> Rig {
        let out_w = out_w.max(1);
        let out_h = out_h.max(1);
        let mut resize = out_w as f32 / NUSC_W as f32;
        let mut t = ImageTransform {
            sensor_w: NUSC_W,
            sensor_h: NUSC_H,
            resize,
            crop_x: 0,
            crop_y: 0,
            out_w,
            out_h,
        };
        if t.resized_h() >= out_h && t.resized_w() >= out_w {
            t.crop_y = t.resized_h() - out_h;
        } else {
            resize = out_h as f32 / NUSC_H as f32;
            t.resize = resize;
            t.crop_x = t.resized_w().saturating_sub(out_w) / 2;
        }
        let cameras = NUSC_CAMERAS
            .iter()
            .map(|&(name, yaw, pos)| {
                Camera::level(
                    name,
                    NUSC_F,
                    NUSC_F,
                    NUSC_W as f32 / 2.0,
                    NUSC_H as f32 / 2.0,
                    yaw,
                    pos,
                )
            })
            .collect();
        Rig {
            cameras,
            transform: t,
        }
    }

    /// Reads a rig file (JSON, format in the module doc) and validates it.
    pub fn from_file(path: &Path) -> Result<Rig> {
        let text = crate::limits::read_text_file(path)?;
        Rig::from_json(&text).map_err(|e| match e {
            Error::Format { msg, .. } | Error::Invalid(msg) => {
                Error::format(path.display().to_string(), msg)
            }
            other => other,
        })
    }

    /// Parses and validates a rig from JSON text.
    pub fn from_json(text: &str) -> Result<Rig> {
        let file: RigFile = serde_json::from_str(text).map_err(|e| Error::format("rig JSON", e))?;
        let mut cameras = Vec::with_capacity(file.cameras.len());
        for (i, c) in file.cameras.into_iter().enumerate() {
            let rotation = match (c.rotation, c.quaternion) {
                (Some(r), None) => r,
                (None, Some(q)) => rotation_from_quaternion(q)
                    .map_err(|m| Error::invalid(format!("camera {i} ({:?}): {m}", c.name)))?,
                (Some(_), Some(_)) => {
                    return Err(Error::invalid(format!(
                        "camera {i} ({:?}): give either rotation or quaternion, not both",
                        c.name
                    )))
                }
                (None, None) => {
                    return Err(Error::invalid(format!(
                        "camera {i} ({:?}): missing rotation (or quaternion)",
                        c.name
                    )))
                }
            };
            cameras.push(Camera {
                name: c.name,
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                rotation,
                translation: c.translation,
            });
        }
        let rig = Rig {
            cameras,
            transform: file.transform,
        };
        rig.validate()?;
        Ok(rig)
    }

    /// The rig as JSON text (rotation matrices), readable by [`Rig::from_json`].
    pub fn to_json(&self) -> String {
        let file = RigFile {
            transform: self.transform,
            cameras: self
                .cameras
                .iter()
                .map(|c| CameraFile {
                    name: c.name.clone(),
                    fx: c.fx,
                    fy: c.fy,
                    cx: c.cx,
                    cy: c.cy,
                    rotation: Some(c.rotation),
                    quaternion: None,
                    translation: c.translation,
                })
                .collect(),
        };
        // Serializing plain numbers and strings cannot fail.
        serde_json::to_string_pretty(&file).unwrap_or_default()
    }

    /// Checks the whole rig: 1..=[`crate::limits::MAX_CAMERAS`] cameras, unique names, each
    /// camera valid, transform valid.
    pub fn validate(&self) -> Result<()> {
        if self.cameras.is_empty() {
            return Err(Error::invalid("rig has no cameras"));
        }
        if self.cameras.len() > crate::limits::MAX_CAMERAS {
            return Err(Error::invalid(format!(
                "rig has {} cameras, the limit is {}",
                self.cameras.len(),
                crate::limits::MAX_CAMERAS
            )));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            c.validate(i)?;
            if let Some(j) = self.cameras[..i].iter().position(|o| o.name == c.name) {
                return Err(Error::invalid(format!(
                    "camera {i}: name {:?} repeats camera {j}",
                    c.name
                )));
            }
        }
        self.transform.validate()
    }
}

impl Rig {
    /// Errors unless the rig feeds `cfg`: one camera per network camera, and the transform's
    /// output exactly the network input size.
    pub fn check_for(&self, cfg: &crate::graph::NetConfig) -> Result<()> {
        if self.cameras.len() != cfg.cameras {
            return Err(Error::invalid(format!(
                "the rig has {} cameras, the network `{}` takes {}",
                self.cameras.len(),
                cfg.name,
                cfg.cameras
            )));
        }
        let t = &self.transform;
        if (t.out_w as usize, t.out_h as usize) != (cfg.image_w, cfg.image_h) {
            return Err(Error::invalid(format!(
                "the rig's output size {}x{} is not the network `{}` input size {}x{}",
                t.out_w, t.out_h, cfg.name, cfg.image_w, cfg.image_h
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_transform_is_bevdet_test_transform() {
        let t = Rig::nuscenes_like(704, 256).transform;
        assert_eq!(t.resize, 0.44);
        assert_eq!((t.resized_w(), t.resized_h()), (704, 396));
        assert_eq!((t.crop_x, t.crop_y), (0, 140));
        let t = Rig::nuscenes_like(176, 64).transform;
        assert_eq!((t.resized_w(), t.resized_h(), t.crop_y), (176, 99, 35));
        // Same vertical field of view below the horizon: the crop keeps the same fraction.
        assert!((64.0 / 99.0 - 256.0 / 396.0f64).abs() < 1e-12);
        // A tall input falls back to height-driven resize with a centred crop.
        let t = Rig::nuscenes_like(100, 200).transform;
        t.validate().unwrap();
        assert_eq!(t.resized_h(), 200);
    }

    #[test]
    fn default_rig_geometry() {
        let rig = Rig::nuscenes_like(704, 256);
        rig.validate().unwrap();
        assert_eq!(rig.cameras.len(), 6);
        // Each camera's optical axis points along its yaw, level.
        for (cam, &(_, yaw, _)) in rig.cameras.iter().zip(NUSC_CAMERAS.iter()) {
            let d = cam.ray_dir_ego(cam.cx, cam.cy);
            let y = (yaw as f64).to_radians();
            assert!((d[0] as f64 - y.cos()).abs() < 1e-6, "{}", cam.name);
            assert!((d[1] as f64 - y.sin()).abs() < 1e-6, "{}", cam.name);
            assert!(d[2].abs() < 1e-6);
        }
        // Front camera: a point 10 m ahead, 1 m left projects left of centre, below the horizon
        // for a point on the ground.
        let front = &rig.cameras[0];
        let (u, v, z) = front.project([11.70, 1.016, 0.0]).unwrap();
        assert!((z - 10.0).abs() < 1e-5);
        assert!((u - (800.0 - 126.64)).abs() < 1e-2, "{u}");
        assert!((v - (450.0 + 1266.4 * 1.51 / 10.0)).abs() < 1e-2, "{v}");
        assert!(front.project([-5.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn rig_file_roundtrip_and_committed_example() {
        let rig = Rig::nuscenes_like(704, 256);
        let back = Rig::from_json(&rig.to_json()).unwrap();
        assert_eq!(back, rig);
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/nuscenes_like.json");
        let file = Rig::from_file(&path).unwrap();
        assert_eq!(file.transform, rig.transform);
        for (a, b) in file.cameras.iter().zip(&rig.cameras) {
            assert_eq!(a.name, b.name);
            assert_eq!((a.fx, a.fy, a.cx, a.cy), (b.fx, b.fy, b.cx, b.cy));
            assert_eq!(a.translation, b.translation);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((a.rotation[i][j] - b.rotation[i][j]).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn quaternion_matches_matrix() {
        // nuScenes-style quaternion of a forward camera: the camera->ego rotation with rows
        // (0, 0, 1), (-1, 0, 0), (0, -1, 0) is the quaternion (0.5, -0.5, 0.5, -0.5).
        let json = r#"{"transform":{"sensor_w":1600,"sensor_h":900,"resize":0.44,"crop_x":0,
            "crop_y":140,"out_w":704,"out_h":256},"cameras":[{"name":"F","fx":1266.4,
            "fy":1266.4,"cx":800,"cy":450,"quaternion":[0.5,-0.5,0.5,-0.5],
            "translation":[1.7,0,1.5]}]}"#;
        let rig = Rig::from_json(json).unwrap();
        let want = rotation_from_ypr(0.0, 0.0, 0.0);
        let got = rig.cameras[0].rotation;
        for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
            assert!((g - w).abs() < 1e-6);
        }
    }

    fn err_of(json: &str) -> String {
        Rig::from_json(json).unwrap_err().to_string()
    }

    #[test]
    fn malformed_rigs_are_errors_naming_the_problem() {
        let good = Rig::nuscenes_like(704, 256).to_json();
        // Not JSON at all.
        assert!(err_of("{").contains("rig JSON"));
        // Unknown field (a typo).
        let typo = good.replacen("\"fx\"", "\"fxx\"", 1);
        assert!(err_of(&typo).contains("fxx"), "{}", err_of(&typo));
        // Negative focal length.
        let mut rig = Rig::nuscenes_like(704, 256);
        rig.cameras[2].fy = -3.0;
        let e = err_of(&rig.to_json());
        assert!(e.contains("CAM_BACK_RIGHT") && e.contains("fy"), "{e}");
        // A reflection instead of a rotation.
        let mut rig = Rig::nuscenes_like(704, 256);
        rig.cameras[0].rotation[0] = rig.cameras[0].rotation[0].map(|v| -v);
        let e = err_of(&rig.to_json());
        assert!(e.contains("determinant"), "{e}");
        // Non-orthonormal.
        let mut rig = Rig::nuscenes_like(704, 256);
        rig.cameras[1].rotation[0][0] += 0.1;
        assert!(err_of(&rig.to_json()).contains("orthonormal"));
        // Crop window outside the resized image.
        let mut rig = Rig::nuscenes_like(704, 256);
        rig.transform.crop_y = 141;
        assert!(err_of(&rig.to_json()).contains("crop window"));
        // Duplicate names and no cameras.
        let mut rig = Rig::nuscenes_like(704, 256);
        rig.cameras[3].name = "CAM_FRONT".into();
        assert!(err_of(&rig.to_json()).contains("repeats"));
        let mut rig = Rig::nuscenes_like(704, 256);
        rig.cameras.clear();
        assert!(err_of(&rig.to_json()).contains("no cameras"));
        // Missing rotation.
        let rig = Rig::nuscenes_like(704, 256);
        let no_rot: serde_json::Value = serde_json::from_str(&rig.to_json()).unwrap();
        let mut v = no_rot.clone();
        v["cameras"][0].as_object_mut().unwrap().remove("rotation");
        assert!(err_of(&v.to_string()).contains("missing rotation"));
        // Missing file names the file.
        let e = Rig::from_file(Path::new("no/such/rig.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("rig.json"), "{e}");
    }

    #[test]
    fn rig_sizes_and_names_are_bounded() {
        let over = |f: &dyn Fn(&mut Rig)| {
            let mut rig = Rig::nuscenes_like(704, 256);
            f(&mut rig);
            err_of(&rig.to_json())
        };
        // A sensor that would make a 30 GB image, a resize that would, an output larger than
        // any network input, more cameras than any network.
        let e = over(&|r| r.transform.sensor_w = 100_000);
        assert!(e.contains("sensor size") && e.contains("8192"), "{e}");
        let e = over(&|r| r.transform.resize = 1000.0);
        assert!(e.contains("resize 1000"), "{e}");
        let e = over(&|r| {
            r.transform = ImageTransform {
                sensor_w: 8192,
                sensor_h: 8192,
                resize: 1.0,
                crop_x: 0,
                crop_y: 0,
                out_w: 8192,
                out_h: 256,
            }
        });
        assert!(e.contains("output size 8192x256"), "{e}");
        let e = over(&|r| {
            let c = r.cameras[0].clone();
            r.cameras = (0..17)
                .map(|i| Camera {
                    name: format!("C{i}"),
                    ..c.clone()
                })
                .collect();
        });
        assert!(e.contains("17 cameras"), "{e}");
        // Camera names become file names: no path separators or hidden names.
        for name in ["../../x", "a/b", ".hidden", "CAM FRONT", &"C".repeat(65)] {
            let e = over(&|r| r.cameras[1].name = name.to_string());
            assert!(e.contains("camera name"), "{name}: {e}");
        }
        // A rig for another network.
        let cfg = crate::graph::NetConfig::tiny();
        let e = Rig::nuscenes_like(704, 256)
            .check_for(&cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("704x256") && e.contains("192x64"), "{e}");
        let mut rig = Rig::nuscenes_like(192, 64);
        rig.cameras.pop();
        let e = rig.check_for(&cfg).unwrap_err().to_string();
        assert!(e.contains("5 cameras"), "{e}");
        Rig::nuscenes_like(192, 64).check_for(&cfg).unwrap();
    }
}
