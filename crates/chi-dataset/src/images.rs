//! PNG (8-bit sRGB colour, 8-bit masks) and single-channel 32-bit float EXR files.
//!
//! EXR files hold one float32 channel named "Y", which OpenCV (`cv2.imread(p, cv2.IMREAD_UNCHANGED)`)
//! and OpenEXR readers return as a single-channel float image.

use std::io::Cursor;
use std::path::Path;

use crate::{write_atomic, DatasetError};

fn image_error(path: &Path, problem: impl ToString) -> DatasetError {
    DatasetError::Image {
        path: path.into(),
        problem: problem.to_string(),
    }
}

fn check_len(
    path: &Path,
    len: usize,
    width: u32,
    height: u32,
    channels: usize,
) -> Result<(), DatasetError> {
    if len != width as usize * height as usize * channels {
        return Err(image_error(
            path,
            format!("{len} values for a {width}x{height}x{channels} image"),
        ));
    }
    Ok(())
}

fn write_png(
    path: &Path,
    bytes: &[u8],
    width: u32,
    height: u32,
    color: image::ExtendedColorType,
) -> Result<(), DatasetError> {
    let mut buf = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut buf),
        bytes,
        width,
        height,
        color,
    )
    .map_err(|e| image_error(path, e))?;
    write_atomic(path, &buf)
}

/// Writes 8-bit sRGB RGB pixels (3 bytes each) as PNG, atomically.
pub fn write_png_rgb(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<(), DatasetError> {
    check_len(path, rgb.len(), width, height, 3)?;
    write_png(path, rgb, width, height, image::ExtendedColorType::Rgb8)
}

/// Writes 8-bit grey pixels as PNG, atomically.
pub fn write_png_gray(
    path: &Path,
    gray: &[u8],
    width: u32,
    height: u32,
) -> Result<(), DatasetError> {
    check_len(path, gray.len(), width, height, 1)?;
    write_png(path, gray, width, height, image::ExtendedColorType::L8)
}

/// Writes 16-bit grey pixels (ids) as PNG, atomically.
pub fn write_png_gray16(
    path: &Path,
    gray: &[u16],
    width: u32,
    height: u32,
) -> Result<(), DatasetError> {
    check_len(path, gray.len(), width, height, 1)?;
    let image = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(width, height, gray.to_vec())
        .ok_or_else(|| image_error(path, "buffer does not match the size"))?;
    let mut buf = Cursor::new(Vec::new());
    image
        .write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| image_error(path, e))?;
    write_atomic(path, buf.get_ref())
}

/// Reads a 16-bit grey PNG: (pixels, width, height).
pub fn read_png_gray16(path: &Path) -> Result<(Vec<u16>, u32, u32), DatasetError> {
    let img = open_png(path)?;
    if img.color() != image::ColorType::L16 {
        return Err(image_error(
            path,
            format!("is {:?}, expected 16-bit grey", img.color()),
        ));
    }
    let img = img.into_luma16();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), w, h))
}

fn open_png(path: &Path) -> Result<image::DynamicImage, DatasetError> {
    let bytes = std::fs::read(path).map_err(DatasetError::io(path))?;
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| image_error(path, e))
}

/// Reads a PNG as 8-bit RGB: (pixels, width, height).
pub fn read_png_rgb(path: &Path) -> Result<(Vec<u8>, u32, u32), DatasetError> {
    let img = open_png(path)?.into_rgb8();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), w, h))
}

/// Reads a PNG as 8-bit grey: (pixels, width, height).
pub fn read_png_gray(path: &Path) -> Result<(Vec<u8>, u32, u32), DatasetError> {
    let img = open_png(path)?.into_luma8();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), w, h))
}

fn write_exr_channels(
    path: &Path,
    channels: Vec<(&str, Vec<f32>)>,
    width: u32,
    height: u32,
) -> Result<(), DatasetError> {
    use exr::prelude::*;
    let channels: Vec<AnyChannel<FlatSamples>> = channels
        .into_iter()
        .map(|(name, values)| AnyChannel::new(name, FlatSamples::F32(values)))
        .collect();
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::named(
            path.file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("values"),
        ),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(channels.into()),
    );
    let mut buf = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut buf)
        .map_err(|e| image_error(path, e))?;
    write_atomic(path, buf.get_ref())
}

/// Writes one float32 channel "Y" as a losslessly compressed EXR, atomically.
pub fn write_exr(path: &Path, values: &[f32], width: u32, height: u32) -> Result<(), DatasetError> {
    check_len(path, values.len(), width, height, 1)?;
    write_exr_channels(path, vec![("Y", values.to_vec())], width, height)
}

/// Writes interleaved float32 vectors (`channels.len()` values per pixel) as the named
/// channels of a losslessly compressed EXR, atomically: e.g. R, G, B = x, y, z of a normal
/// (OpenCV's `imread` returns them as B, G, R).
pub fn write_exr_vectors(
    path: &Path,
    values: &[f32],
    channels: &[&str],
    width: u32,
    height: u32,
) -> Result<(), DatasetError> {
    let n = channels.len();
    check_len(path, values.len(), width, height, n)?;
    let channel = |c: usize| {
        values
            .iter()
            .skip(c)
            .step_by(n)
            .copied()
            .collect::<Vec<f32>>()
    };
    write_exr_channels(
        path,
        channels
            .iter()
            .enumerate()
            .map(|(c, &name)| (name, channel(c)))
            .collect(),
        width,
        height,
    )
}

/// The named float channels of an EXR: (channels in the order of `names`, width, height).
fn read_exr_channels(
    path: &Path,
    names: &[&str],
) -> Result<(Vec<Vec<f32>>, u32, u32), DatasetError> {
    use exr::prelude::*;
    // one thread: a parallel read builds a thread pool for every file
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_file(path)
        .map_err(|e| image_error(path, e))?;
    let layer = image.layer_data;
    let size = layer.size;
    let channels = names
        .iter()
        .map(|&name| {
            layer
                .channel_data
                .list
                .iter()
                .find(|c| c.name == Text::from(name))
                .map(|c| c.sample_data.values_as_f32().collect())
                .ok_or_else(|| image_error(path, format!("no channel named {name}")))
        })
        .collect::<std::result::Result<_, DatasetError>>()?;
    Ok((channels, size.width() as u32, size.height() as u32))
}

/// Reads a single-channel float EXR written by [`write_exr`]: (values, width, height).
pub fn read_exr(path: &Path) -> Result<(Vec<f32>, u32, u32), DatasetError> {
    let (mut channels, w, h) = read_exr_channels(path, &["Y"])?;
    Ok((channels.remove(0), w, h))
}

/// Reads the named channels of an EXR written by [`write_exr_vectors`] as interleaved vectors:
/// (values, width, height).
pub fn read_exr_vectors(
    path: &Path,
    channels: &[&str],
) -> Result<(Vec<f32>, u32, u32), DatasetError> {
    let (planes, w, h) = read_exr_channels(path, channels)?;
    let values = (0..planes[0].len())
        .flat_map(|k| planes.iter().map(move |p| p[k]))
        .collect();
    Ok((values, w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_and_png_round_trip_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let values: Vec<f32> = (0..12).map(|i| i as f32 * 0.123_456_7 + 1e-7).collect();
        let p = dir.path().join("range.exr");
        write_exr(&p, &values, 4, 3).unwrap();
        assert_eq!(read_exr(&p).unwrap(), (values, 4, 3));
        let rgb: Vec<u8> = (0..36).map(|i| (i * 7) as u8).collect();
        let p = dir.path().join("rgb.png");
        write_png_rgb(&p, &rgb, 4, 3).unwrap();
        assert_eq!(read_png_rgb(&p).unwrap(), (rgb, 4, 3));
        let err = write_exr(&p, &[1.0; 5], 4, 3).unwrap_err().to_string();
        assert!(err.contains("5 values for a 4x3x1 image"), "{err}");
        let xyz: Vec<f32> = (0..36).map(|i| i as f32 * -0.25 + 1e-6).collect();
        let p = dir.path().join("normal.exr");
        write_exr_vectors(&p, &xyz, &["R", "G", "B"], 4, 3).unwrap();
        assert_eq!(
            read_exr_vectors(&p, &["R", "G", "B"]).unwrap(),
            (xyz.clone(), 4, 3)
        );
        let err = write_exr_vectors(&p, &xyz, &["R", "G"], 4, 3)
            .unwrap_err()
            .to_string();
        assert!(err.contains("36 values for a 4x3x2 image"), "{err}");
        let err = read_exr(&p).unwrap_err().to_string();
        assert!(err.contains("no channel named Y"), "{err}");
        let ids: Vec<u16> = (0..12).map(|i| i * 5000 + 7).collect();
        let p = dir.path().join("instance.png");
        write_png_gray16(&p, &ids, 4, 3).unwrap();
        assert_eq!(read_png_gray16(&p).unwrap(), (ids, 4, 3));
        let err = read_png_gray16(&dir.path().join("rgb.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("expected 16-bit grey"), "{err}");
        let err = read_exr(&dir.path().join("rgb.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("rgb.png"), "{err}");
    }
}
