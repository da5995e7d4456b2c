//! Frame sources shared by calibration, validation, the host simulation and the demo: each
//! frame is the six camera images (as the float network's normalized input and as the raw
//! pixels the INT8 engine takes) with the ego pose.

use image::RgbImage;

use crate::bev::EgoPose;
use crate::graph::NetConfig;
use crate::rig::Rig;
use crate::scene::input::{to_input_tensor, to_u8_tensor};
use crate::scene::{Scene, SceneConfig};
use crate::{Error, Result};

/// One frame of camera input.
#[derive(Debug, Clone)]
pub struct FrameData {
    /// Float network input `[N][3][H][W]`, ImageNet-normalized.
    pub images: Vec<f32>,
    /// The same images as raw pixels `[N][3][H][W]`.
    pub pixels_nchw: Vec<u8>,
    /// The raw pixels in the INT8 engine's order `[N][H][W][3]`.
    pub pixels_nhwc: Vec<u8>,
    /// Ego pose in the world.
    pub pose: EgoPose,
}

/// `[N][C][H][W]` -> `[N][H][W][C]`.
pub fn nchw_to_nhwc<T: Copy + Default>(
    x: &[T],
    n: usize,
    c: usize,
    h: usize,
    w: usize,
) -> Result<Vec<T>> {
    if x.len() != n * c * h * w {
        return Err(Error::invalid(format!(
            "tensor of {} elements is not {n} x {c} x {h} x {w}",
            x.len()
        )));
    }
    let mut o = vec![T::default(); x.len()];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..h {
                for xx in 0..w {
                    o[((b * h + y) * w + xx) * c + ch] = x[((b * c + ch) * h + y) * w + xx];
                }
            }
        }
    }
    Ok(o)
}

/// `[N][H][W][C]` -> `[N][C][H][W]`.
pub fn nhwc_to_nchw<T: Copy + Default>(
    x: &[T],
    n: usize,
    h: usize,
    w: usize,
    c: usize,
) -> Result<Vec<T>> {
    if x.len() != n * c * h * w {
        return Err(Error::invalid(format!(
            "tensor of {} elements is not {n} x {h} x {w} x {c}",
            x.len()
        )));
    }
    let mut o = vec![T::default(); x.len()];
    for b in 0..n {
        for y in 0..h {
            for xx in 0..w {
                for ch in 0..c {
                    o[((b * c + ch) * h + y) * w + xx] = x[((b * h + y) * w + xx) * c + ch];
                }
            }
        }
    }
    Ok(o)
}

impl FrameData {
    /// A frame from camera images at the network's input size.
    pub fn from_images(images: &[RgbImage], pose: EgoPose) -> Result<Self> {
        let f = to_input_tensor(images)?;
        let p = to_u8_tensor(images)?;
        let (w, h) = images
            .first()
            .map(|i| (i.width() as usize, i.height() as usize))
            .ok_or_else(|| Error::invalid("a frame needs camera images"))?;
        let nhwc = nchw_to_nhwc(&p, images.len(), 3, h, w)?;
        Ok(Self {
            images: f,
            pixels_nchw: p,
            pixels_nhwc: nhwc,
            pose,
        })
    }

    /// Checks the frame against the network's input size.
    pub fn check(&self, cfg: &NetConfig) -> Result<()> {
        let want = cfg.cameras * 3 * cfg.image_h * cfg.image_w;
        if self.images.len() != want || self.pixels_nhwc.len() != want {
            return Err(Error::invalid(format!(
                "frame has {} values, the `{}` network takes {} cameras of {} x {} (= {want})",
                self.pixels_nhwc.len(),
                cfg.name,
                cfg.cameras,
                cfg.image_w,
                cfg.image_h
            )));
        }
        Ok(())
    }
}

/// `frames` frames of the synthetic scene of `seed`, rendered for `rig`.
/// At most [`crate::limits::MAX_SEQUENCE_FRAMES`], checked before the scene is generated.
pub fn scene_frames(seed: u64, frames: usize, rig: &Rig) -> Result<Vec<FrameData>> {
    crate::limits::check_sequence_frames("frames of a synthetic scene", frames)?;
    let cfg = SceneConfig {
        frames: frames.max(1),
        ..SceneConfig::default()
    };
    let scene = Scene::generate(seed, &cfg);
    (0..frames)
        .map(|f| {
            let fr = scene.frame(f, rig)?;
            FrameData::from_images(&fr.images, fr.pose)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_round_trip() {
        let x: Vec<u16> = (0..2 * 3 * 4 * 5).collect();
        let y = nchw_to_nhwc(&x, 2, 3, 4, 5).unwrap();
        // Element (n=1, c=2, h=3, w=4) sits at ((1*4+3)*5+4)*3+2 in NHWC.
        assert_eq!(y[((4 + 3) * 5 + 4) * 3 + 2], x[((3 + 2) * 4 + 3) * 5 + 4]);
        assert_eq!(nhwc_to_nchw(&y, 2, 4, 5, 3).unwrap(), x);
        assert!(nchw_to_nhwc(&x, 2, 3, 4, 4).is_err());
    }
}
