//! Images: the size of a PNG or JPEG file from its header, the pixels of one (8-bit RGB), and
//! a bilinear resize — what MDN-VO's data pipeline reads frames with.

use crate::error::{DataError, Result};
use std::io::Read;
use std::path::Path;

/// Width and height of a PNG or JPEG image, read from its header. `record` names the frame in
/// errors.
pub fn image_size(path: &Path, record: &str) -> Result<(u32, u32)> {
    let err = |reason: String| DataError::Image {
        path: path.to_path_buf(),
        record: record.to_string(),
        reason,
    };
    let mut f = std::fs::File::open(path).map_err(|e| err(format!("cannot open: {e}")))?;
    // Enough for a PNG's IHDR and for JPEG headers with their EXIF and tables.
    let mut buf = Vec::with_capacity(1 << 16);
    f.by_ref()
        .take(1 << 20)
        .read_to_end(&mut buf)
        .map_err(|e| err(format!("cannot read: {e}")))?;
    if buf.starts_with(b"\x89PNG\r\n\x1a\n") {
        if buf.len() < 24 || &buf[12..16] != b"IHDR" {
            return Err(err("truncated PNG header (no IHDR chunk)".into()));
        }
        let be = |i: usize| u32::from_be_bytes([buf[i], buf[i + 1], buf[i + 2], buf[i + 3]]);
        return Ok((be(16), be(20)));
    }
    if buf.starts_with(&[0xFF, 0xD8]) {
        let mut i = 2;
        while i + 4 <= buf.len() {
            if buf[i] != 0xFF {
                return Err(err(format!("malformed JPEG: no marker at byte {i}")));
            }
            let marker = buf[i + 1];
            if marker == 0xFF {
                i += 1;
                continue;
            }
            let len = u16::from_be_bytes([buf[i + 2], buf[i + 3]]) as usize;
            // Start-of-frame markers (baseline, progressive, …) carry the size.
            if matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC) {
                if i + 9 > buf.len() {
                    break;
                }
                let h = u16::from_be_bytes([buf[i + 5], buf[i + 6]]) as u32;
                let w = u16::from_be_bytes([buf[i + 7], buf[i + 8]]) as u32;
                return Ok((w, h));
            }
            i += 2 + len;
        }
        return Err(err("truncated JPEG: no start-of-frame header".into()));
    }
    Err(err("not a PNG or JPEG file".into()))
}

/// A minimal valid PNG of `w × h` grey pixels (for tests and generated fixtures).
pub fn tiny_png(w: u32, h: u32) -> Vec<u8> {
    fn crc(data: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn adler(data: &[u8]) -> u32 {
        let (mut a, mut b) = (1u32, 0u32);
        for &d in data {
            a = (a + d as u32) % 65521;
            b = (b + a) % 65521;
        }
        (b << 16) | a
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend(data);
        out.extend(&body);
        out.extend(crc(&body).to_be_bytes());
    }
    let mut raw = Vec::new();
    for y in 0..h {
        raw.push(0u8);
        raw.extend((0..w).map(|x| ((x + y) % 256) as u8));
    }
    // Stored (uncompressed) deflate blocks of at most 65535 bytes.
    let mut z = vec![0x78, 0x01];
    let chunks: Vec<&[u8]> = raw.chunks(65535).collect();
    for (i, c) in chunks.iter().enumerate() {
        z.push(u8::from(i + 1 == chunks.len()));
        z.extend((c.len() as u16).to_le_bytes());
        z.extend((!(c.len() as u16)).to_le_bytes());
        z.extend(*c);
    }
    z.extend(adler(&raw).to_be_bytes());
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &z);
    chunk(&mut out, b"IEND", &[]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_png_and_jpeg_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        std::fs::write(&p, tiny_png(37, 11)).unwrap();
        assert_eq!(image_size(&p, "x").unwrap(), (37, 11));
        let shared = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/nuscenes-mini-fixture/samples/CAM_FRONT");
        if let Some(jpg) = std::fs::read_dir(&shared).ok().and_then(|mut d| d.next()) {
            assert_eq!(image_size(&jpg.unwrap().path(), "x").unwrap(), (160, 90));
        }
        std::fs::write(&p, b"GIF89a").unwrap();
        let e = image_size(&p, "seq 00 image_2 #3").unwrap_err().to_string();
        assert!(e.contains("not a PNG or JPEG") && e.contains("#3"), "{e}");
        std::fs::write(&p, &tiny_png(4, 4)[..14]).unwrap();
        assert!(
            image_size(&p, "x")
                .unwrap_err()
                .to_string()
                .contains("truncated")
        );
    }
}

/// An 8-bit RGB image, row-major, `rgb.len() == 3 · width · height`.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Interleaved R, G, B bytes, row by row.
    pub rgb: Vec<u8>,
}

/// Decodes a PNG (8-bit grey, grey+alpha, RGB or RGBA; 16-bit is reduced to 8) or a JPEG (any
/// colour space zune-jpeg reads, converted to RGB) into RGB. `record` names the frame in errors.
pub fn decode_rgb(path: &Path, record: &str) -> Result<RgbImage> {
    let err = |reason: String| DataError::Image {
        path: path.to_path_buf(),
        record: record.to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read: {e}")))?;
    decode_rgb_bytes(&bytes).map_err(err)
}

/// [`decode_rgb`] of bytes in memory; the error says what is wrong with them.
pub fn decode_rgb_bytes(bytes: &[u8]) -> std::result::Result<RgbImage, String> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = decoder.read_info().map_err(|e| format!("PNG: {e}"))?;
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| "PNG: too large".to_string())?;
        let mut buf = vec![0u8; size];
        let info = reader
            .next_frame(&mut buf)
            .map_err(|e| format!("PNG: {e}"))?;
        buf.truncate(info.buffer_size());
        let (w, h) = (info.width, info.height);
        let n = w as usize * h as usize;
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err("PNG: palette not expanded".into());
            }
        };
        if buf.len() < n * channels {
            return Err(format!(
                "PNG: {} bytes of pixels for {w}×{h}×{channels}",
                buf.len()
            ));
        }
        let rgb = match channels {
            3 => buf,
            4 => buf
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            _ => buf
                .chunks_exact(channels)
                .flat_map(|p| [p[0], p[0], p[0]])
                .collect(),
        };
        return Ok(RgbImage {
            width: w,
            height: h,
            rgb,
        });
    }
    if bytes.starts_with(&[0xFF, 0xD8]) {
        let options = zune_jpeg::zune_core::options::DecoderOptions::default()
            .jpeg_set_out_colorspace(zune_jpeg::zune_core::colorspace::ColorSpace::RGB);
        let mut decoder = zune_jpeg::JpegDecoder::new_with_options(
            zune_jpeg::zune_core::bytestream::ZCursor::new(bytes),
            options,
        );
        let rgb = decoder.decode().map_err(|e| format!("JPEG: {e:?}"))?;
        let info = decoder
            .info()
            .ok_or_else(|| "JPEG: no image information".to_string())?;
        let (w, h) = (info.width as u32, info.height as u32);
        if rgb.len() != 3 * w as usize * h as usize {
            return Err(format!(
                "JPEG: {} bytes of pixels for {w}×{h} RGB",
                rgb.len()
            ));
        }
        return Ok(RgbImage {
            width: w,
            height: h,
            rgb,
        });
    }
    Err("not a PNG or JPEG file".into())
}

impl RgbImage {
    /// Bilinear resize to `w × h` (pixel centres aligned, as OpenCV's `INTER_LINEAR` and
    /// PyTorch's `align_corners=False`, without antialiasing); the same size is a copy.
    pub fn resize(&self, w: u32, h: u32) -> RgbImage {
        if (w, h) == (self.width, self.height) {
            return self.clone();
        }
        let (sw, sh) = (self.width as usize, self.height as usize);
        let (dw, dh) = (w as usize, h as usize);
        let axis = |d: usize, s: usize| -> Vec<(usize, usize, f32)> {
            let scale = s as f32 / d as f32;
            (0..d)
                .map(|i| {
                    let x = ((i as f32 + 0.5) * scale - 0.5).max(0.0);
                    let x0 = (x.floor() as usize).min(s - 1);
                    let x1 = (x0 + 1).min(s - 1);
                    (x0, x1, x - x0 as f32)
                })
                .collect()
        };
        let xs = axis(dw, sw);
        let ys = axis(dh, sh);
        let mut rgb = vec![0u8; dw * dh * 3];
        for (y, &(y0, y1, fy)) in ys.iter().enumerate() {
            for (x, &(x0, x1, fx)) in xs.iter().enumerate() {
                for c in 0..3 {
                    let p = |yy: usize, xx: usize| self.rgb[(yy * sw + xx) * 3 + c] as f32;
                    let top = p(y0, x0) * (1.0 - fx) + p(y0, x1) * fx;
                    let bottom = p(y1, x0) * (1.0 - fx) + p(y1, x1) * fx;
                    let v = top * (1.0 - fy) + bottom * fy;
                    rgb[(y * dw + x) * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        RgbImage {
            width: w,
            height: h,
            rgb,
        }
    }
}
