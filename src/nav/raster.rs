//! Raster images as bytes: decode and encode the two formats dpoom meets, PNG (maps, 16-bit
//! depth images, pictures) through the `png` crate and netpbm PGM (ROS `map_server` maps)
//! parsed here.
//!
//! Entry points: [`decode`] (format detected from the bytes), [`decode_png`], [`decode_pgm`],
//! [`encode_png`] and [`encode_pgm`]. Every decoded image comes out as a [`Raster`]: row-major
//! samples from the top row down, 1 to 4 channels, each sample a `u16` with its format's maximum
//! in [`Raster::max_value`] (255 for 8-bit images, 65535 for 16-bit PNG, the PGM's maxval).
//!
//! Why not the `image` crate: dpoom needs exactly these two formats, and `image` (with its colour
//! management dependencies) was the slowest dependency of the whole build, about a fifth of CI's
//! compile time. `png` is the codec `image` itself uses; PGM is a header and raw samples.

use std::io::Cursor;

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum RasterError {
    #[error("{origin}: unrecognised image format (expected PNG or a binary/ASCII PGM, P5/P2)")]
    UnknownFormat { origin: String },
    #[error("{origin}: {message}")]
    Png { origin: String, message: String },
    #[error("{origin}: bad PGM: {message}")]
    Pgm { origin: String, message: String },
    #[error("{origin}: empty image ({width} x {height})")]
    Empty {
        origin: String,
        width: usize,
        height: usize,
    },
    #[error("cannot encode a {width} x {height} x {channels} image from {samples} samples")]
    Shape {
        width: usize,
        height: usize,
        channels: usize,
        samples: usize,
    },
}

/// A decoded image: `width * height * channels` samples, row-major from the top row, channels
/// interleaved (gray, gray+alpha, RGB or RGBA).
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// The value of full intensity: 255 (8-bit), 65535 (16-bit) or a PGM's maxval.
    pub max_value: u16,
    pub samples: Vec<u16>,
}

impl Raster {
    /// Sample `c` of pixel (x, y), y = 0 the top row.
    pub fn sample(&self, x: usize, y: usize, c: usize) -> u16 {
        self.samples[(y * self.width + x) * self.channels + c]
    }

    /// Pixel (x, y) as gray on a 0..=255 scale: the gray channel, or the mean of R, G and B
    /// (alpha ignored), rescaled from [`Self::max_value`].
    pub fn gray_255(&self, x: usize, y: usize) -> f64 {
        let v = if self.channels >= 3 {
            (self.sample(x, y, 0) as f64 + self.sample(x, y, 1) as f64 + self.sample(x, y, 2) as f64) / 3.0
        } else {
            self.sample(x, y, 0) as f64
        };
        v * 255.0 / self.max_value.max(1) as f64
    }

    /// Whether this is a single-channel 16-bit image (a depth image).
    pub fn is_gray16(&self) -> bool {
        self.channels == 1 && self.max_value == u16::MAX
    }
}

const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";

/// Decodes PNG or PGM, told apart by their first bytes. `origin` names the data in errors.
pub fn decode(bytes: &[u8], origin: &str) -> Result<Raster, RasterError> {
    if bytes.starts_with(PNG_SIGNATURE) {
        decode_png(bytes, origin)
    } else if bytes.starts_with(b"P5") || bytes.starts_with(b"P2") {
        decode_pgm(bytes, origin)
    } else {
        Err(RasterError::UnknownFormat { origin: origin.into() })
    }
}

/// Decodes a PNG of any colour type and bit depth: palettes and 1/2/4-bit gray are expanded
/// to 8 bits, transparency to an alpha channel; 16-bit samples stay 16-bit.
pub fn decode_png(bytes: &[u8], origin: &str) -> Result<Raster, RasterError> {
    let err = |e: png::DecodingError| RasterError::Png {
        origin: origin.into(),
        message: e.to_string(),
    };
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(err)?;
    let size = reader.output_buffer_size().ok_or_else(|| RasterError::Png {
        origin: origin.into(),
        message: "image too large to decode".into(),
    })?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(err)?;
    let (width, height) = (info.width as usize, info.height as usize);
    if width == 0 || height == 0 {
        return Err(RasterError::Empty {
            origin: origin.into(),
            width,
            height,
        });
    }
    let channels = info.color_type.samples();
    let sixteen = info.bit_depth == png::BitDepth::Sixteen;
    let row_samples = width * channels;
    let mut samples = Vec::with_capacity(row_samples * height);
    for row in buf.chunks(info.line_size).take(height) {
        if sixteen {
            samples.extend(
                row[..2 * row_samples]
                    .chunks_exact(2)
                    .map(|b| u16::from_be_bytes([b[0], b[1]])),
            );
        } else {
            samples.extend(row[..row_samples].iter().map(|&b| b as u16));
        }
    }
    Ok(Raster {
        width,
        height,
        channels,
        max_value: if sixteen { u16::MAX } else { 255 },
        samples,
    })
}

/// Decodes a netpbm graymap: binary P5 (8- or 16-bit big-endian samples by maxval) or ASCII
/// P2, with `#` comments in the header.
pub fn decode_pgm(bytes: &[u8], origin: &str) -> Result<Raster, RasterError> {
    let bad = |message: String| RasterError::Pgm {
        origin: origin.into(),
        message,
    };
    let binary = match bytes.get(..2) {
        Some(b"P5") => true,
        Some(b"P2") => false,
        _ => return Err(bad("missing the P5/P2 magic number".into())),
    };
    let mut pos = 2;
    let mut header = [0usize; 3];
    for (k, name) in ["width", "height", "maxval"].iter().enumerate() {
        // Skip whitespace and comments up to the next token.
        loop {
            match bytes.get(pos) {
                Some(c) if c.is_ascii_whitespace() => pos += 1,
                Some(b'#') => {
                    while bytes.get(pos).is_some_and(|&c| c != b'\n') {
                        pos += 1;
                    }
                }
                _ => break,
            }
        }
        let start = pos;
        while bytes.get(pos).is_some_and(u8::is_ascii_digit) {
            pos += 1;
        }
        let token = std::str::from_utf8(&bytes[start..pos]).unwrap_or("");
        header[k] = token
            .parse()
            .map_err(|_| bad(format!("{name} is not a number (at byte {start})")))?;
    }
    let [width, height, maxval] = header;
    if width == 0 || height == 0 {
        return Err(RasterError::Empty {
            origin: origin.into(),
            width,
            height,
        });
    }
    if !(1..=65535).contains(&maxval) {
        return Err(bad(format!("maxval {maxval} is outside 1..=65535")));
    }
    let n = width
        .checked_mul(height)
        .filter(|&n| n <= (1 << 30))
        .ok_or_else(|| bad(format!("{width} x {height} is too large")))?;
    let mut samples = Vec::with_capacity(n);
    if binary {
        // Exactly one whitespace byte ends the header.
        if !bytes.get(pos).is_some_and(u8::is_ascii_whitespace) {
            return Err(bad("no whitespace after maxval".into()));
        }
        let data = &bytes[pos + 1..];
        let per = if maxval > 255 { 2 } else { 1 };
        if data.len() < n * per {
            return Err(bad(format!(
                "truncated: {} of {} pixel bytes for {width} x {height}",
                data.len(),
                n * per
            )));
        }
        if per == 1 {
            samples.extend(data[..n].iter().map(|&b| b as u16));
        } else {
            samples.extend(data[..2 * n].chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])));
        }
    } else {
        let text = std::str::from_utf8(&bytes[pos..]).map_err(|_| bad("ASCII PGM data is not text".into()))?;
        for (k, tok) in text.split_ascii_whitespace().take(n).enumerate() {
            let v: u32 = tok
                .parse()
                .map_err(|_| bad(format!("sample {k} `{tok}` is not a number")))?;
            samples.push(v.min(65535) as u16);
        }
        if samples.len() < n {
            return Err(bad(format!("truncated: {} of {n} samples", samples.len())));
        }
    }
    if let Some(k) = samples.iter().position(|&s| s as usize > maxval) {
        return Err(bad(format!("sample {k} = {} exceeds maxval {maxval}", samples[k])));
    }
    Ok(Raster {
        width,
        height,
        channels: 1,
        max_value: maxval as u16,
        samples,
    })
}

/// Encodes 8-bit gray (1 channel), gray+alpha (2), RGB (3) or RGBA (4) samples as PNG.
pub fn encode_png(width: usize, height: usize, channels: usize, samples: &[u8]) -> Result<Vec<u8>, RasterError> {
    encode_png_bytes(width, height, channels, png::BitDepth::Eight, samples, samples.len())
}

/// Encodes a 16-bit single-channel image (a depth image in sensor units) as PNG.
pub fn encode_png_gray16(width: usize, height: usize, samples: &[u16]) -> Result<Vec<u8>, RasterError> {
    let bytes: Vec<u8> = samples.iter().flat_map(|s| s.to_be_bytes()).collect();
    encode_png_bytes(width, height, 1, png::BitDepth::Sixteen, &bytes, samples.len())
}

fn encode_png_bytes(
    width: usize,
    height: usize,
    channels: usize,
    depth: png::BitDepth,
    bytes: &[u8],
    sample_count: usize,
) -> Result<Vec<u8>, RasterError> {
    let shape = RasterError::Shape {
        width,
        height,
        channels,
        samples: sample_count,
    };
    let color = match channels {
        1 => png::ColorType::Grayscale,
        2 => png::ColorType::GrayscaleAlpha,
        3 => png::ColorType::Rgb,
        4 => png::ColorType::Rgba,
        _ => return Err(shape),
    };
    if width == 0 || height == 0 || sample_count != width * height * channels {
        return Err(shape);
    }
    let (Ok(w), Ok(h)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(shape);
    };
    let mut out = Vec::new();
    let err = |e: png::EncodingError| RasterError::Png {
        origin: "<encoder>".into(),
        message: e.to_string(),
    };
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(color);
    enc.set_depth(depth);
    let mut writer = enc.write_header().map_err(err)?;
    writer.write_image_data(bytes).map_err(err)?;
    writer.finish().map_err(err)?;
    Ok(out)
}

/// Encodes 8-bit gray samples (top row first) as a binary PGM (P5) with one comment line.
pub fn encode_pgm(width: usize, height: usize, samples: &[u8], comment: &str) -> Result<Vec<u8>, RasterError> {
    if width == 0 || height == 0 || samples.len() != width * height {
        return Err(RasterError::Shape {
            width,
            height,
            channels: 1,
            samples: samples.len(),
        });
    }
    let comment = comment.replace(['\n', '\r'], " ");
    let mut out = format!("P5\n# {comment}\n{width} {height}\n255\n").into_bytes();
    out.extend_from_slice(samples);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_gray_rgb_and_16_bit() {
        let gray: Vec<u8> = (0..12).map(|i| i * 20).collect();
        let r = decode(&encode_png(4, 3, 1, &gray).unwrap(), "t").unwrap();
        assert_eq!((r.width, r.height, r.channels, r.max_value), (4, 3, 1, 255));
        assert_eq!(r.samples, gray.iter().map(|&v| v as u16).collect::<Vec<_>>());
        assert_eq!(r.sample(1, 2, 0), 180);

        let rgb: Vec<u8> = (0..18).map(|i| (i * 13) as u8).collect();
        let r = decode_png(&encode_png(3, 2, 3, &rgb).unwrap(), "t").unwrap();
        assert_eq!(r.channels, 3);
        assert_eq!(r.gray_255(0, 0), (0.0 + 13.0 + 26.0) / 3.0);

        let depth: Vec<u16> = vec![0, 1, 1000, 65535, 4242, 7];
        let r = decode(&encode_png_gray16(3, 2, &depth).unwrap(), "t").unwrap();
        assert!(r.is_gray16());
        assert_eq!(r.samples, depth);
        assert!((r.gray_255(0, 1) - 255.0).abs() < 1e-12);
    }

    #[test]
    fn pgm_binary_ascii_comments_and_16_bit() {
        let img = encode_pgm(3, 2, &[0, 205, 254, 1, 2, 3], "a\nb").unwrap();
        let r = decode(&img, "m.pgm").unwrap();
        assert_eq!((r.width, r.height, r.max_value), (3, 2, 255));
        assert_eq!(r.samples, vec![0, 205, 254, 1, 2, 3]);

        let ascii = b"P2\n# made by hand\n2 2 # trailing comment\n15\n0 15\n7 3\n";
        let r = decode(ascii, "a.pgm").unwrap();
        assert_eq!((r.max_value, r.samples.clone()), (15, vec![0, 15, 7, 3]));
        assert_eq!(r.gray_255(1, 0), 255.0);

        let mut wide = b"P5 2 1 1000\n".to_vec();
        wide.extend_from_slice(&[0x03, 0xE8, 0x00, 0x01]);
        assert_eq!(decode_pgm(&wide, "w").unwrap().samples, vec![1000, 1]);
    }

    #[test]
    fn bad_images_say_what_is_wrong() {
        let e = decode(b"GIF89a", "x.gif").unwrap_err();
        assert!(e.to_string().contains("x.gif") && e.to_string().contains("unrecognised"));
        let e = decode(b"P5\n4 4\n255\n\x00\x00", "cut.pgm").unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains("cut.pgm"), "{e}");
        let e = decode(b"P5\nfour 4\n255\n", "h.pgm").unwrap_err().to_string();
        assert!(e.contains("width"), "{e}");
        let e = decode(b"P2 1 1 9 12", "v.pgm").unwrap_err().to_string();
        assert!(e.contains("exceeds maxval"), "{e}");
        let e = decode(b"P5 0 3 255\n", "z.pgm").unwrap_err();
        assert!(matches!(e, RasterError::Empty { .. }));
        let mut png = encode_png(4, 4, 1, &[9; 16]).unwrap();
        png.truncate(png.len() - 20);
        assert!(matches!(decode(&png, "p").unwrap_err(), RasterError::Png { .. }));
        assert!(encode_png(2, 2, 3, &[0; 5]).is_err());
        assert!(encode_png(2, 2, 5, &[0; 20]).is_err());
    }
}
