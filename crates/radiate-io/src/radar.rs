//! Radar images: RADIATE's Navtech Cartesian (1152x1152) and polar (400 wide x 576 high) PNGs,
//! 8-bit grey, decoded into `image::GrayImage` buffers; plus the radar grid geometry.

use std::path::Path;

use crate::error::{Error, Result};

/// Side of the Cartesian radar image in pixels (RADIATE SDK; data-specs/radiate.md, Cartesian radar image).
pub const CARTESIAN_SIZE: u32 = 1152;
/// Metres per Cartesian pixel and per polar range bin (SDK `radar_calib.range_res`, 0.173611).
pub const RANGE_RESOLUTION_M: f64 = 0.173611;
/// Pixel column/row of the sensor in the Cartesian image (SDK: the image centre, 576).
pub const SENSOR_PIXEL: f64 = 576.0;
/// Polar image width: azimuths, 0.9 deg each, column 0 = forward, clockwise (SDK
/// `azimuth_cells`).
pub const POLAR_AZIMUTHS: u32 = 400;
/// Polar image height: range bins, row 0 = 0 m (SDK `range_cells`, 576 x 0.173611 m = 100 m).
pub const POLAR_RANGE_BINS: u32 = 576;

/// The ego vehicle around the radar (metres in the radar frame): its roof reaches
/// [`EGO_FRONT_M`] ahead of the antenna, [`EGO_REAR_M`] behind and [`EGO_HALF_WIDTH_M`] to either
/// side. Measured on RADIATE's own images (the fog_6_0 sample's polar frames): the body's return
/// lies within about +-20 degrees of straight behind at 2.6 m and fades out 3.6-5.7 m behind
/// (docs/SYNTHETIC.md, "The ego vehicle"). RADIATE never annotates the ego, and no other road
/// user can stand inside it.
pub const EGO_FRONT_M: f64 = 1.0;
/// See [`EGO_FRONT_M`].
pub const EGO_REAR_M: f64 = 5.0;
/// See [`EGO_FRONT_M`].
pub const EGO_HALF_WIDTH_M: f64 = 1.0;

/// Whether the point `x` m to the right of and `y` m ahead of the radar lies inside the ego
/// vehicle's outline ([`EGO_FRONT_M`]).
pub fn inside_ego(x: f64, y: f64) -> bool {
    x.abs() < EGO_HALF_WIDTH_M && y < EGO_FRONT_M && y > -EGO_REAR_M
}

/// Radar images are `image`'s 8-bit grey buffer (row-major, `width * height` bytes).
pub use image::GrayImage;

/// Cartesian pixel (column, row; pixel centres at integer + 0.5 are not assumed) to metres in
/// the radar frame (x right, y forward): `x = (col - 576) * 0.173611`, `y = (576 - row) *
/// 0.173611` (data-specs/radiate.md, Cartesian radar image).
pub fn pixel_to_metres(col: f64, row: f64) -> (f64, f64) {
    ((col - SENSOR_PIXEL) * RANGE_RESOLUTION_M, (SENSOR_PIXEL - row) * RANGE_RESOLUTION_M)
}

/// Metres in the radar frame (x right, y forward) to Cartesian pixel (column, row), the inverse
/// of [`pixel_to_metres`].
pub fn metres_to_pixel(x: f64, y: f64) -> (f64, f64) {
    (x / RANGE_RESOLUTION_M + SENSOR_PIXEL, SENSOR_PIXEL - y / RANGE_RESOLUTION_M)
}

/// Reads a Cartesian radar PNG: must be 1152x1152, 8-bit grey (PNG colour type 0).
pub fn read_radar_cartesian(path: &Path) -> Result<GrayImage> {
    read_gray_png_as(path, Some((CARTESIAN_SIZE, CARTESIAN_SIZE)), "radar Cartesian image")
}

/// Reads a polar radar PNG: must be 400 wide x 576 high, 8-bit grey.
pub fn read_radar_polar(path: &Path) -> Result<GrayImage> {
    read_gray_png_as(path, Some((POLAR_AZIMUTHS, POLAR_RANGE_BINS)), "radar polar image")
}

/// The largest grey image read without a required size, pixels (16384 x 16384 = 256 MiB): the
/// header is checked before any buffer is allocated, so a PNG cannot claim more.
pub const MAX_IMAGE_PIXELS: u64 = 16_384 * 16_384;

/// Reads any 8-bit grey PNG, optionally requiring a size `(width, height)`.
pub fn read_gray_png(path: &Path, expected: Option<(u32, u32)>) -> Result<GrayImage> {
    read_gray_png_as(path, expected, "image")
}

/// Decodes an 8-bit grey PNG from memory (`path` for error messages), optionally requiring a
/// size `(width, height)`. The header is checked before any pixel is decoded; pixels are
/// decoded with the `png` crate (CRCs checked), which measured about twice as fast as zune-png
/// on RADIATE's radar images (benches/png_decode.rs, docs/BENCHMARKS.md).
pub fn decode_gray_png(bytes: &[u8], path: &Path, expected: Option<(u32, u32)>) -> Result<GrayImage> {
    decode_gray_png_as(bytes, path, expected, "image")
}

fn read_gray_png_as(path: &Path, expected: Option<(u32, u32)>, what: &'static str) -> Result<GrayImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_gray_png_as(&bytes, path, expected, what)
}

fn decode_gray_png_as(
    bytes: &[u8],
    path: &Path,
    expected: Option<(u32, u32)>,
    what: &'static str,
) -> Result<GrayImage> {
    let header = check_header(bytes, path, expected, what)?;
    let decode_err = |reason: String| Error::PngDecode { path: path.to_path_buf(), reason };
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| decode_err(e.to_string()))?;
    let mut data = vec![0u8; header.width as usize * header.height as usize];
    let info = reader.next_frame(&mut data).map_err(|e| decode_err(e.to_string()))?;
    if info.buffer_size() != data.len() {
        return Err(decode_err(format!(
            "decoded {} bytes for a {}x{} grey image",
            info.buffer_size(),
            header.width,
            header.height
        )));
    }
    GrayImage::from_raw(header.width, header.height, data)
        .ok_or_else(|| decode_err(format!("no {}x{} grey image fits the decoded bytes", header.width, header.height)))
}

/// The fields of a PNG's IHDR chunk that matter here.
struct Header {
    width: u32,
    height: u32,
}

/// Reads the IHDR chunk (the PNG spec puts it first, at byte 8) and checks colour type 0 (grey),
/// bit depth 8 and, if given, the size.
fn check_header(bytes: &[u8], path: &Path, expected: Option<(u32, u32)>, what: &'static str) -> Result<Header> {
    const SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";
    let decode_err = |reason: &str| Error::PngDecode { path: path.to_path_buf(), reason: reason.to_string() };
    if bytes.len() < 8 || &bytes[..8] != SIGNATURE {
        return Err(decode_err("not a PNG file (bad signature)"));
    }
    if bytes.len() < 8 + 8 + 13 || &bytes[12..16] != b"IHDR" {
        return Err(decode_err("truncated or missing IHDR header"));
    }
    let be32 = |at: usize| u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let (width, height) = (be32(16), be32(20));
    let (bit_depth, colour_type) = (bytes[24], bytes[25]);
    let colour = match colour_type {
        0 => "grey",
        2 => "RGB",
        3 => "palette",
        4 => "grey+alpha",
        6 => "RGBA",
        _ => "unknown-colour",
    };
    let expected_size = expected.unwrap_or((width, height));
    let too_big = u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS || width == 0 || height == 0;
    if colour_type != 0 || bit_depth != 8 || (width, height) != expected_size || too_big {
        let expected_text = match expected {
            Some((w, h)) => format!("{w}x{h} 8-bit grey"),
            None => format!("8-bit grey, 1 to {MAX_IMAGE_PIXELS} pixels"),
        };
        return Err(Error::PngFormat {
            path: path.to_path_buf(),
            what,
            found: format!("{width}x{height} {bit_depth}-bit {colour}"),
            expected: expected_text,
        });
    }
    Ok(Header { width, height })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Encodes a grey PNG with the `png` crate.
    fn encode(width: u32, height: u32, colour: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, width, height);
        encoder.set_color(colour);
        encoder.set_depth(depth);
        let mut writer = encoder.write_header().unwrap();
        writer.write_image_data(data).unwrap();
        writer.finish().unwrap();
        out
    }

    fn gradient(width: u32, height: u32) -> Vec<u8> {
        (0..width * height).map(|i| (i * 7 % 251) as u8).collect()
    }

    #[test]
    fn decodes_the_pixels_written() {
        let pixels = gradient(40, 30);
        let bytes = encode(40, 30, png::ColorType::Grayscale, png::BitDepth::Eight, &pixels);
        let image = decode_gray_png(&bytes, Path::new("x.png"), Some((40, 30))).unwrap();
        assert_eq!(image.dimensions(), (40, 30));
        assert_eq!(image.as_raw(), &pixels);
        assert_eq!(image.get_pixel(39, 29).0, [pixels[30 * 40 - 1]]);
    }

    #[test]
    fn wrong_size_or_depth_names_both() {
        let path = Path::new("Navtech_Cartesian/000001.png");
        let bytes = encode(40, 30, png::ColorType::Grayscale, png::BitDepth::Eight, &gradient(40, 30));
        let msg =
            decode_gray_png_as(&bytes, path, Some((1152, 1152)), "radar Cartesian image").unwrap_err().to_string();
        assert_eq!(
            msg,
            "Navtech_Cartesian/000001.png: radar Cartesian image is 40x30 8-bit grey, expected 1152x1152 8-bit grey"
        );
        let rgb = encode(4, 3, png::ColorType::Rgb, png::BitDepth::Eight, &[0; 36]);
        let msg = decode_gray_png(&rgb, path, None).unwrap_err().to_string();
        assert_eq!(
            msg,
            "Navtech_Cartesian/000001.png: image is 4x3 8-bit RGB, expected 8-bit grey, 1 to 268435456 pixels"
        );
        // A header claiming a huge image is refused before anything is allocated.
        let mut huge = encode(4, 3, png::ColorType::Grayscale, png::BitDepth::Eight, &[0; 12]);
        huge[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        huge[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let msg = decode_gray_png(&huge, path, None).unwrap_err().to_string();
        assert!(msg.contains("100000x100000") && msg.contains("268435456 pixels"), "{msg}");
        let deep = encode(4, 3, png::ColorType::Grayscale, png::BitDepth::Sixteen, &[0; 24]);
        let msg = decode_gray_png(&deep, path, Some((4, 3))).unwrap_err().to_string();
        assert_eq!(msg, "Navtech_Cartesian/000001.png: image is 4x3 16-bit grey, expected 4x3 8-bit grey");
    }

    #[test]
    fn truncated_png_is_a_decode_error_naming_the_file() {
        let bytes = encode(64, 64, png::ColorType::Grayscale, png::BitDepth::Eight, &gradient(64, 64));
        let path = Path::new("p.png");
        for cut in [bytes.len() / 2, 20, 5] {
            let msg = decode_gray_png(&bytes[..cut], path, None).unwrap_err().to_string();
            assert!(msg.starts_with("p.png: cannot decode PNG: "), "cut {cut}: {msg}");
        }
    }

    #[test]
    fn grid_geometry_matches_the_sdk() {
        assert_eq!(pixel_to_metres(576.0, 576.0), (0.0, 0.0));
        let (x, y) = pixel_to_metres(1152.0, 0.0);
        assert!((x - 100.0).abs() < 1e-3 && (y - 100.0).abs() < 1e-3);
        let (c, r) = metres_to_pixel(x, y);
        assert!((c - 1152.0).abs() < 1e-9 && r.abs() < 1e-9);
    }
}
