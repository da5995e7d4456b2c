//! Real camera images as network input, and images -> input tensors.
//!
//! Loading: one PNG or JPEG per rig camera, each exactly the rig's sensor size; it is resized by
//! the rig's `resize` to `round(sensor_w * resize) x round(sensor_h * resize)` (bilinear,
//! `image`'s `Triangle` filter) and cropped at `(crop_x, crop_y)` to `out_w x out_h`, as
//! BEVDet's test-time transform. Errors name the file.
//!
//! Tensors: `[N][3][H][W]` in RGB channel order. The f32 tensor is normalized with the
//! ImageNet constants BEVDet/BEVDepth use (`img_norm_cfg`, on 0-255 pixel values):
//! `x = (p - mean) / std`, mean = (123.675, 116.28, 103.53), std = (58.395, 57.12, 57.375).
//! The u8 tensor is the raw pixels in the same layout (the INT8 path folds the normalization
//! into the first convolution's input quantization).

use std::path::Path;

use image::imageops::FilterType;
use image::RgbImage;

use crate::rig::{ImageTransform, Rig};
use crate::{Error, Result};

/// ImageNet mean per RGB channel, on 0-255 values.
pub const IMAGENET_MEAN: [f32; 3] = [123.675, 116.28, 103.53];
/// ImageNet standard deviation per RGB channel, on 0-255 values.
pub const IMAGENET_STD: [f32; 3] = [58.395, 57.12, 57.375];

/// Reads a PNG or JPEG as RGB.
pub fn load_image(path: &Path) -> Result<RgbImage> {
    let bytes = crate::limits::read_bounded(path, crate::limits::MAX_IMAGE_FILE_BYTES)?;
    let img = image::load_from_memory(&bytes)
        .map_err(|e| Error::format(path.display().to_string(), e))?;
    Ok(img.to_rgb8())
}

/// Reads a camera image that must be exactly `width x height`: the size is read from the
/// header and checked before anything is decoded, and the decoder runs with that size as its
/// limit (and an allocation limit of twice the RGBA image), so a huge or lying image is an
/// error naming the file, not a large allocation.
pub fn load_image_sized(path: &Path, width: u32, height: u32) -> Result<RgbImage> {
    let what = || path.display().to_string();
    let open = || -> Result<image::ImageReader<std::io::BufReader<std::fs::File>>> {
        image::ImageReader::open(path)
            .map_err(|e| Error::io(path, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))
    };
    let (w, h) = open()?
        .into_dimensions()
        .map_err(|e| Error::format(what(), e))?;
    if (w, h) != (width, height) {
        return Err(Error::format(
            what(),
            format!("image is {w}x{h}, the rig's sensor is {width}x{height} (checked from the header, not decoded)"),
        ));
    }
    let mut reader = open()?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (1 << 20));
    reader.limits(limits);
    let img = reader.decode().map_err(|e| Error::format(what(), e))?;
    Ok(img.to_rgb8())
}

/// Applies the rig's transform (resize, then crop) to a sensor image; `what` names the image
/// in errors.
pub fn apply_transform(img: &RgbImage, t: &ImageTransform, what: &str) -> Result<RgbImage> {
    t.validate()?;
    if img.dimensions() != (t.sensor_w, t.sensor_h) {
        return Err(Error::format(
            what,
            format!(
                "image is {}x{}, the rig's sensor is {}x{}",
                img.width(),
                img.height(),
                t.sensor_w,
                t.sensor_h
            ),
        ));
    }
    let (rw, rh) = (t.resized_w(), t.resized_h());
    let resized = if (rw, rh) == img.dimensions() {
        img.clone()
    } else {
        image::imageops::resize(img, rw, rh, FilterType::Triangle)
    };
    Ok(image::imageops::crop_imm(&resized, t.crop_x, t.crop_y, t.out_w, t.out_h).to_image())
}

/// Loads one image per rig camera (in rig order; each checked against the rig's sensor size
/// from its header before it is decoded, [`load_image_sized`]) and transforms each to the
/// network input.
pub fn load_camera_images<P: AsRef<Path>>(paths: &[P], rig: &Rig) -> Result<Vec<RgbImage>> {
    if paths.len() != rig.cameras.len() {
        return Err(Error::invalid(format!(
            "{} image files given, the rig has {} cameras",
            paths.len(),
            rig.cameras.len()
        )));
    }
    paths
        .iter()
        .map(|p| {
            let p = p.as_ref();
            let t = &rig.transform;
            let img = load_image_sized(p, t.sensor_w, t.sensor_h)?;
            apply_transform(&img, t, &p.display().to_string())
        })
        .collect()
}

fn check_same_size(images: &[RgbImage]) -> Result<(u32, u32)> {
    let first = images
        .first()
        .ok_or_else(|| Error::invalid("no images for the input tensor"))?;
    let dims = first.dimensions();
    if let Some((i, im)) = images
        .iter()
        .enumerate()
        .find(|(_, im)| im.dimensions() != dims)
    {
        return Err(Error::invalid(format!(
            "image {i} is {}x{}, image 0 is {}x{}",
            im.width(),
            im.height(),
            dims.0,
            dims.1
        )));
    }
    Ok(dims)
}

/// The f32 network input `[N][3][H][W]`, ImageNet-normalized (see the module doc).
pub fn to_input_tensor(images: &[RgbImage]) -> Result<Vec<f32>> {
    let (w, h) = check_same_size(images)?;
    let plane = (w * h) as usize;
    let mut out = vec![0.0f32; images.len() * 3 * plane];
    for (n, im) in images.iter().enumerate() {
        for (i, px) in im.pixels().enumerate() {
            for c in 0..3 {
                out[(n * 3 + c) * plane + i] =
                    (px.0[c] as f32 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            }
        }
    }
    Ok(out)
}

/// The raw u8 input `[N][3][H][W]` (RGB, unnormalized).
pub fn to_u8_tensor(images: &[RgbImage]) -> Result<Vec<u8>> {
    let (w, h) = check_same_size(images)?;
    let plane = (w * h) as usize;
    let mut out = vec![0u8; images.len() * 3 * plane];
    for (n, im) in images.iter().enumerate() {
        for (i, px) in im.pixels().enumerate() {
            for c in 0..3 {
                out[(n * 3 + c) * plane + i] = px.0[c];
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("quadbev-input-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn pattern(w: u32, h: u32, k: u8) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            Rgb([
                (x % 256) as u8,
                (y % 256) as u8,
                k.wrapping_add((x / 7 + y / 5) as u8),
            ])
        })
    }

    #[test]
    fn png_round_trip_through_the_transform() {
        // A sensor 64 x 40, resize 1 (crop only) so the expected output is exact.
        let t = ImageTransform {
            sensor_w: 64,
            sensor_h: 40,
            resize: 1.0,
            crop_x: 8,
            crop_y: 10,
            out_w: 48,
            out_h: 24,
        };
        let mut rig = Rig::nuscenes_like(48, 24);
        rig.transform = t;
        let dir = temp_dir("rt");
        let paths: Vec<_> = (0..6)
            .map(|i| {
                let p = dir.join(format!("cam{i}.png"));
                pattern(64, 40, i as u8 * 30).save(&p).unwrap();
                p
            })
            .collect();
        let imgs = load_camera_images(&paths, &rig).unwrap();
        for (i, im) in imgs.iter().enumerate() {
            let src = pattern(64, 40, i as u8 * 30);
            assert_eq!(im.dimensions(), (48, 24));
            for y in 0..24 {
                for x in 0..48 {
                    assert_eq!(im.get_pixel(x, y), src.get_pixel(x + 8, y + 10));
                }
            }
        }
        // With a resize of 0.5 a constant image stays constant and gets the resized size.
        let t2 = ImageTransform {
            sensor_w: 64,
            sensor_h: 40,
            resize: 0.5,
            crop_x: 0,
            crop_y: 4,
            out_w: 32,
            out_h: 16,
        };
        let flat = RgbImage::from_pixel(64, 40, Rgb([10, 200, 77]));
        let p = dir.join("flat.jpg");
        flat.save(&p).unwrap();
        let img = apply_transform(&load_image(&p).unwrap(), &t2, "flat.jpg").unwrap();
        assert_eq!(img.dimensions(), (32, 16));
        for px in img.pixels() {
            // JPEG is lossy: a flat colour comes back within a few levels.
            for c in 0..3 {
                assert!((px.0[c] as i32 - flat.get_pixel(0, 0).0[c] as i32).abs() <= 3);
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn missing_wrong_size_and_garbage_files_are_errors_naming_the_file() {
        let rig = Rig::nuscenes_like(176, 64);
        let dir = temp_dir("err");
        let good: Vec<_> = (0..6)
            .map(|i| {
                let p = dir.join(format!("ok{i}.png"));
                RgbImage::new(1600, 900).save(&p).unwrap();
                p
            })
            .collect();
        assert!(load_camera_images(&good, &rig).is_ok());
        let mut paths = good.clone();
        paths[2] = dir.join("missing.png");
        let e = load_camera_images(&paths, &rig).unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");
        let small = dir.join("small.png");
        RgbImage::new(800, 450).save(&small).unwrap();
        paths[2] = small;
        let e = load_camera_images(&paths, &rig).unwrap_err().to_string();
        assert!(
            e.contains("small.png") && e.contains("800x450") && e.contains("1600x900"),
            "{e}"
        );
        let junk = dir.join("junk.png");
        std::fs::write(&junk, b"not an image").unwrap();
        paths[2] = junk;
        let e = load_camera_images(&paths, &rig).unwrap_err().to_string();
        assert!(e.contains("junk.png"), "{e}");
        let e = load_camera_images(&good[..5], &rig)
            .unwrap_err()
            .to_string();
        assert!(e.contains("5 image files"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn tensors_layout_and_normalization() {
        let a = RgbImage::from_fn(3, 2, |x, y| Rgb([x as u8, y as u8, 200]));
        let b = RgbImage::from_pixel(3, 2, Rgb([124, 116, 104]));
        let t = to_input_tensor(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(t.len(), 2 * 3 * 6);
        // Image 0, channel 0 (R), pixel (x 2, y 1) = index 5: value 2.
        assert_eq!(t[5], (2.0 - 123.675) / 58.395);
        // Image 0, channel 1 (G) at (x 0, y 1): value 1.
        assert_eq!(t[6 + 3], (1.0 - 116.28) / 57.12);
        // Image 1, channel 2 (B): 104.
        assert_eq!(t[(3 + 2) * 6], (104.0 - 103.53) / 57.375);
        let u = to_u8_tensor(&[a, b]).unwrap();
        assert_eq!(&u[0..6], &[0, 1, 2, 0, 1, 2]);
        assert_eq!(&u[6..12], &[0, 0, 0, 1, 1, 1]);
        assert_eq!(u[12], 200);
        assert_eq!(u[18], 124);
        assert!(to_u8_tensor(&[]).is_err());
        let c = RgbImage::new(2, 2);
        assert!(to_input_tensor(&[RgbImage::new(3, 2), c]).is_err());
    }

    #[test]
    fn sensor_render_loaded_through_the_transform_matches_the_input_render() {
        // The same scene rendered at the sensor size and brought to the network input by the
        // loader's resize + crop agrees with rendering at the input size directly: the image
        // transform and the renderer use the same geometry. A sensor 4x smaller than nuScenes
        // (intrinsics scaled) keeps the test fast.
        use crate::scene::render::{render_camera, Resolution};
        use crate::scene::{Scene, SceneConfig};
        let mut rig = Rig::nuscenes_like(176, 64);
        for c in &mut rig.cameras {
            c.fx /= 4.0;
            c.fy /= 4.0;
            c.cx /= 4.0;
            c.cy /= 4.0;
        }
        rig.transform = ImageTransform {
            sensor_w: 400,
            sensor_h: 225,
            resize: 0.44,
            crop_x: 0,
            crop_y: 35,
            out_w: 176,
            out_h: 64,
        };
        rig.validate().unwrap();
        let scene = Scene::generate(4, &SceneConfig::default());
        let sensor = render_camera(&scene, 0, &rig, 0, Resolution::Sensor).unwrap();
        let direct = render_camera(&scene, 0, &rig, 0, Resolution::Input).unwrap();
        let loaded = apply_transform(&sensor, &rig.transform, "sensor render").unwrap();
        let diff = |a: &RgbImage, b: &RgbImage| {
            let s: u64 = a
                .as_raw()
                .iter()
                .zip(b.as_raw())
                .map(|(&x, &y)| (x as i64 - y as i64).unsigned_abs())
                .sum();
            s as f64 / a.as_raw().len() as f64
        };
        let d = diff(&loaded, &direct);
        assert!(d < 6.0, "mean abs difference {d}");
        // A crop off by 4 rows is clearly worse: the comparison can tell geometry apart.
        let mut shifted = rig.transform;
        shifted.crop_y = 31;
        let wrong = apply_transform(&sensor, &shifted, "shifted").unwrap();
        let dw = diff(&wrong, &direct);
        assert!(dw > 1.5 * d, "{dw} vs {d}");
    }
}
