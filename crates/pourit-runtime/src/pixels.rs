//! Pixels from messages: a compressed picture's size read from its header (nothing is
//! decompressed before it is known to be the camera's), compressed and raw camera frames as
//! RGB, and an oracle's mask. Every failure is a typed [`PixelError`] a caller can match.

use image::RgbImage;
use pourit_core::mask::Mask;
use pourit_session::inputs::{ImageMsg, RawLayout};

/// Why a picture's pixels could not be had.
#[derive(Debug, thiserror::Error)]
pub enum PixelError {
    #[error("unsupported format {0:?} (jpeg, png)")]
    UnsupportedFormat(String),
    #[error("unsupported raw encoding {0:?} (rgb8, bgr8, rgba8, bgra8, mono8)")]
    UnsupportedEncoding(String),
    #[error("{width}x{height} raw image")]
    Empty { width: u32, height: u32 },
    #[error("step {step} is less than width x {bytes_per_pixel} = {row} bytes")]
    StrideTooShort { step: u32, bytes_per_pixel: usize, row: usize },
    #[error("{len} bytes, a {width}x{height} {encoding} image with step {step} needs {need}")]
    TooShort { len: usize, width: u32, height: u32, encoding: String, step: u32, need: usize },
    #[error("the raw image's size overflows")]
    Overflow,
    #[error("{0}")]
    Decode(#[source] image::ImageError),
    #[error("{width}x{height}, but the image is {image_width}x{image_height}")]
    WrongSize { width: u32, height: u32, image_width: u32, image_height: u32 },
    #[error("format {0:?}, expected \"png\" (lossless)")]
    LossyMask(String),
    #[error("{0}")]
    Mask(#[source] pourit_core::Error),
}

fn compressed_format(format: &str) -> Result<image::ImageFormat, PixelError> {
    match format {
        "jpeg" | "jpg" => Ok(image::ImageFormat::Jpeg),
        "png" => Ok(image::ImageFormat::Png),
        other => Err(PixelError::UnsupportedFormat(other.into())),
    }
}

/// The size a picture claims: a raw frame's layout, or a compressed picture's header (nothing
/// is decompressed).
pub fn picture_size(img: &ImageMsg) -> Result<(u32, u32), PixelError> {
    match &img.raw {
        Some(layout) => Ok((layout.width, layout.height)),
        None => {
            let fmt = compressed_format(&img.format)?;
            image::ImageReader::with_format(std::io::Cursor::new(&img.data), fmt).into_dimensions().map_err(PixelError::Decode)
        }
    }
}

/// Checks a raw frame's encoding, stride and length against its layout without converting it
/// (compressed pictures: nothing to check before decoding).
pub fn check_raw(img: &ImageMsg) -> Result<(), PixelError> {
    match &img.raw {
        Some(layout) => raw_row_bytes(&img.format, layout, img.data.len()).map(|_| ()),
        None => Ok(()),
    }
}

/// The RGB pixels of a camera frame (compressed or raw).
pub fn rgb_from_message(img: &ImageMsg) -> Result<RgbImage, PixelError> {
    match &img.raw {
        Some(layout) => rgb_from_raw(&img.format, layout, &img.data),
        None => {
            let fmt = compressed_format(&img.format)?;
            Ok(image::load_from_memory_with_format(&img.data, fmt).map_err(PixelError::Decode)?.into_rgb8())
        }
    }
}

/// A raw frame (`foxglove.RawImage`) as RGB: `rgb8` is copied row by row, `bgr8`, `rgba8`,
/// `bgra8` and `mono8` are converted; the stride and the data length are checked first.
pub fn rgb_from_raw(encoding: &str, layout: &RawLayout, data: &[u8]) -> Result<RgbImage, PixelError> {
    let row = raw_row_bytes(encoding, layout, data.len())?;
    let (w, h, step) = (layout.width as usize, layout.height as usize, layout.step as usize);
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let r = &data[y * step..y * step + row];
        match encoding {
            "rgb8" => out.extend_from_slice(r),
            "bgr8" => r.chunks_exact(3).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            "rgba8" => r.chunks_exact(4).for_each(|p| out.extend_from_slice(&p[..3])),
            "bgra8" => r.chunks_exact(4).for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            _ => r.iter().for_each(|&v| out.extend_from_slice(&[v, v, v])),
        }
    }
    RgbImage::from_raw(layout.width, layout.height, out).ok_or(PixelError::Overflow)
}

/// The bytes of one row of a raw frame, once its encoding, stride and length (`len` bytes) are
/// known to fit its layout.
fn raw_row_bytes(encoding: &str, layout: &RawLayout, len: usize) -> Result<usize, PixelError> {
    let bpp: usize = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" | "8UC1" => 1,
        other => return Err(PixelError::UnsupportedEncoding(other.into())),
    };
    let (w, h, step) = (layout.width as usize, layout.height as usize, layout.step as usize);
    let row = w.checked_mul(bpp).ok_or(PixelError::Overflow)?;
    if w == 0 || h == 0 {
        return Err(PixelError::Empty { width: layout.width, height: layout.height });
    }
    if step < row {
        return Err(PixelError::StrideTooShort { step: layout.step, bytes_per_pixel: bpp, row });
    }
    let need = step.checked_mul(h - 1).and_then(|n| n.checked_add(row)).ok_or(PixelError::Overflow)?;
    if len < need {
        return Err(PixelError::TooShort { len, width: layout.width, height: layout.height, encoding: encoding.into(), step: layout.step, need });
    }
    Ok(row)
}

/// An oracle mask message as a mask of the image's size (PNG, any colour type; non-zero =
/// liquid). Its header is checked before it is decompressed.
pub fn mask_from_message(m: &ImageMsg, width: u32, height: u32) -> Result<Mask, PixelError> {
    if m.format != "png" {
        return Err(PixelError::LossyMask(m.format.clone()));
    }
    let wrong = |w: u32, h: u32| PixelError::WrongSize { width: w, height: h, image_width: width, image_height: height };
    let (w, h) = image::ImageReader::with_format(std::io::Cursor::new(&m.data), image::ImageFormat::Png).into_dimensions().map_err(PixelError::Decode)?;
    if (w, h) != (width, height) {
        return Err(wrong(w, h));
    }
    let grey = image::load_from_memory_with_format(&m.data, image::ImageFormat::Png).map_err(PixelError::Decode)?.into_luma8();
    if grey.dimensions() != (width, height) {
        return Err(wrong(grey.width(), grey.height()));
    }
    Mask::from_bytes(width, height, grey.as_raw()).map_err(PixelError::Mask)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_frames_convert_with_their_stride_and_encoding() {
        // 2x2 pixels, rows padded to 8 bytes.
        let layout = RawLayout { width: 2, height: 2, step: 8 };
        let bgr = [3, 2, 1, 6, 5, 4, 0, 0, 9, 8, 7, 12, 11, 10, 0, 0];
        assert_eq!(rgb_from_raw("bgr8", &layout, &bgr).unwrap().as_raw(), &vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        let rgb = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12];
        assert_eq!(rgb_from_raw("rgb8", &layout, &rgb).unwrap().as_raw(), &vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        let mono = RawLayout { width: 2, height: 1, step: 2 };
        assert_eq!(rgb_from_raw("mono8", &mono, &[7, 9]).unwrap().as_raw(), &vec![7, 7, 7, 9, 9, 9]);
        let bgra = RawLayout { width: 1, height: 1, step: 4 };
        assert_eq!(rgb_from_raw("bgra8", &bgra, &[3, 2, 1, 255]).unwrap().as_raw(), &vec![1, 2, 3]);
        // Too few bytes, a stride shorter than a row, an unknown encoding, a huge claim: each its
        // own variant, with the numbers in the message.
        let e = rgb_from_raw("rgb8", &layout, &rgb[..13]).unwrap_err();
        assert!(matches!(e, PixelError::TooShort { len: 13, need: 14, .. }) && e.to_string().contains("needs 14"), "{e}");
        let e = rgb_from_raw("rgb8", &RawLayout { width: 2, height: 2, step: 5 }, &rgb).unwrap_err();
        assert!(matches!(e, PixelError::StrideTooShort { step: 5, row: 6, .. }), "{e}");
        assert!(matches!(rgb_from_raw("yuv422", &layout, &rgb), Err(PixelError::UnsupportedEncoding(e)) if e == "yuv422"));
        assert!(matches!(rgb_from_raw("mono8", &RawLayout { width: u32::MAX / 2, height: u32::MAX, step: u32::MAX }, &rgb), Err(PixelError::TooShort { len: 14, .. })));
        assert!(matches!(rgb_from_raw("rgb8", &RawLayout { width: u32::MAX, height: 2, step: 8 }, &rgb), Err(PixelError::StrideTooShort { .. })));
        assert!(matches!(rgb_from_raw("rgb8", &RawLayout { width: 0, height: 2, step: 0 }, &rgb), Err(PixelError::Empty { width: 0, height: 2 })));
    }

    #[test]
    fn compressed_pictures_are_sized_from_their_header() {
        let png = pourit_session::outputs::png(5, 3, &[7u8; 45], image::ExtendedColorType::Rgb8).unwrap();
        let msg = |format: &str, data: Vec<u8>| ImageMsg { stamp_ns: 0, format: format.into(), data, raw: None };
        assert_eq!(picture_size(&msg("png", png.clone())).unwrap(), (5, 3));
        assert_eq!(rgb_from_message(&msg("png", png.clone())).unwrap().dimensions(), (5, 3));
        assert!(matches!(picture_size(&msg("bmp", png.clone())), Err(PixelError::UnsupportedFormat(f)) if f == "bmp"));
        assert!(matches!(rgb_from_message(&msg("jpeg", b"\xff\xd8 nope".to_vec())), Err(PixelError::Decode(_))));
        // Masks: lossless only, the image's size only.
        assert!(matches!(mask_from_message(&msg("jpeg", png.clone()), 5, 3), Err(PixelError::LossyMask(_))));
        let e = mask_from_message(&msg("png", png.clone()), 4, 3).unwrap_err();
        assert!(matches!(e, PixelError::WrongSize { width: 5, height: 3, image_width: 4, image_height: 3 }), "{e}");
        assert_eq!(mask_from_message(&msg("png", png), 5, 3).unwrap().count(), 15);
    }
}
