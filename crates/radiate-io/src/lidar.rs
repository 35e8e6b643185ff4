//! Lidar point clouds: RADIATE's `velo_lidar/NNNNNN.csv` (`x,y,z,intensity,ring`, no header)
//! read with a hand-written byte scanner (no per-line allocation) and `fast-float2`.

use std::path::Path;

use crate::error::{Error, Result};

/// One Lidar return in the radar frame: x right, y forward, z up, metres (data-specs/radiate.md,
/// Lidar CSV). `#[repr(C)]` so slices can be handed to other code as plain memory.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[repr(C)]
pub struct LidarPoint {
    /// Metres to the right.
    pub x: f32,
    /// Metres forward.
    pub y: f32,
    /// Metres up.
    pub z: f32,
    /// Return intensity, 0-255 in RADIATE.
    pub intensity: f32,
    /// Laser ring, 0 = lowest beam (HDL-32E: 0-31).
    pub ring: u8,
}

const FIELD_NAMES: [&str; 5] = ["x", "y", "z", "intensity", "ring"];

/// Parses a Lidar CSV's bytes (`path` for error messages). Every non-blank line is one point
/// `x,y,z,intensity,ring`; the FIRST line is a point too (RADIATE CSVs have no header; the
/// SDK's pandas reader wrongly drops it). Floats may use exponent notation (`7.6207e-05`);
/// spaces or tabs around a field are allowed; `\r\n` line ends are accepted; blank lines are
/// ignored. The ring must be an integer in 0..=255 (`17` or `17.0`). Non-finite values are
/// errors.
pub fn parse_lidar_csv(bytes: &[u8], path: &Path) -> Result<Vec<LidarPoint>> {
    // ~31 bytes per line in RADIATE's files; over-reserving a little is cheaper than regrowing.
    let mut points = Vec::with_capacity(bytes.len() / 28 + 1);
    let mut pos = 0;
    let mut line_no = 0;
    while pos < bytes.len() {
        line_no += 1;
        let line_start = pos;
        if let Some((point, used)) = parse_strict_line(&bytes[pos..]) {
            points.push(point);
            pos += used;
            continue;
        }
        match parse_point(bytes, &mut pos) {
            Ok(Some(point)) => points.push(point),
            Ok(None) => {}
            Err(fault) => return Err(fault.into_error(bytes, line_start, line_no, path)),
        }
    }
    Ok(points)
}

/// Reads and parses a Lidar CSV (see [`parse_lidar_csv`]).
pub fn read_lidar_csv(path: &Path) -> Result<Vec<LidarPoint>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_lidar_csv(&bytes, path)
}

/// The fast path for the exact shape RADIATE writes, `x,y,z,intensity,ring\n` with every float
/// inside [`parse_decimal_f32`]'s range and no blanks: returns the point and the bytes used
/// (newline included). `None` sends the line to the general parser, which accepts the rest and
/// reports errors.
#[inline(always)]
fn parse_strict_line(s: &[u8]) -> Option<(LidarPoint, usize)> {
    let mut i = 0;
    let mut values = [0f32; 4];
    for value in &mut values {
        let (v, used) = parse_decimal_f32(s.get(i..)?)?;
        i += used;
        if *s.get(i)? != b',' {
            return None;
        }
        i += 1;
        *value = v;
    }
    let mut ring: u32 = 0;
    let ring_start = i;
    while let Some(&b) = s.get(i) {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        // Saturating: a long digit run is refused below, in debug and release alike.
        ring = ring.saturating_mul(10).saturating_add(d as u32);
        i += 1;
    }
    if i == ring_start || i - ring_start > 3 || ring > 255 {
        return None;
    }
    match s.get(i) {
        Some(b'\n') => i += 1,
        None => {}
        Some(_) => return None,
    }
    let [x, y, z, intensity] = values;
    Some((LidarPoint { x, y, z, intensity, ring: ring as u8 }, i))
}

/// What went wrong on a line, resolved to an [`Error`] only on the (cold) error path.
enum Fault {
    /// Field `field` (0-based) is malformed; its text spans `start..end`.
    Field { field: usize, start: usize, end: usize, expected: &'static str },
    /// The line has the wrong number of fields.
    Count,
}

impl Fault {
    #[cold]
    fn into_error(self, bytes: &[u8], line_start: usize, line: usize, path: &Path) -> Error {
        let line_end = memchr_newline(bytes, line_start);
        let line_text = &bytes[line_start..line_end];
        let line_text = line_text.strip_suffix(b"\r").unwrap_or(line_text);
        match self {
            Fault::Field { field, start, end, expected } => Error::LidarField {
                path: path.to_path_buf(),
                line,
                field: field + 1,
                name: FIELD_NAMES[field],
                expected,
                text: String::from_utf8_lossy(&bytes[start..end.min(line_end)]).into_owned(),
            },
            Fault::Count => Error::LidarFieldCount {
                path: path.to_path_buf(),
                line,
                found: line_text.split(|&b| b == b',').count(),
                text: String::from_utf8_lossy(line_text).into_owned(),
            },
        }
    }
}

fn memchr_newline(bytes: &[u8], from: usize) -> usize {
    bytes[from..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| from + i)
}

#[inline]
fn skip_blanks(bytes: &[u8], pos: &mut usize) {
    while *pos < bytes.len() && matches!(bytes[*pos], b' ' | b'\t') {
        *pos += 1;
    }
}

/// The largest |x|, |y| or |z| a return may have, metres: ten times the HDL-32E's 100 m range
/// (its datasheet); anything farther is a corrupt value, not a point beyond the BEV grid.
pub const MAX_COORD_M: f32 = 1000.0;

const BEYOND_RANGE: &str = "is beyond 1000 m, not a Lidar return";

/// End of the field starting at `pos` (the next `,`, `\r`, `\n` or end of input).
#[cold]
fn field_end(bytes: &[u8], pos: usize) -> usize {
    bytes[pos..].iter().position(|&b| matches!(b, b',' | b'\n' | b'\r')).map_or(bytes.len(), |i| pos + i)
}

/// Parses one line starting at `*pos`, leaving `*pos` after its `\n`. `Ok(None)` for a blank
/// line.
#[inline]
fn parse_point(bytes: &[u8], pos: &mut usize) -> Result<Option<LidarPoint>, Fault> {
    let mut p = *pos;
    skip_blanks(bytes, &mut p);
    // Blank line?
    match bytes.get(p) {
        None => {
            *pos = p;
            return Ok(None);
        }
        Some(b'\n') => {
            *pos = p + 1;
            return Ok(None);
        }
        Some(b'\r') if bytes.get(p + 1).is_none_or(|&b| b == b'\n') => {
            *pos = (p + 2).min(bytes.len());
            return Ok(None);
        }
        _ => {}
    }
    let mut values = [0f32; 4];
    for (field, value) in values.iter_mut().enumerate() {
        let start = p;
        *value = parse_float_field(bytes, &mut p, field)?;
        if field < 3 && value.abs() > MAX_COORD_M {
            return Err(Fault::Field { field, start, end: field_end(bytes, start), expected: BEYOND_RANGE });
        }
        expect_comma(bytes, &mut p)?;
    }
    let ring = parse_ring(bytes, &mut p)?;
    skip_blanks(bytes, &mut p);
    match bytes.get(p) {
        None => {}
        Some(b'\n') => p += 1,
        Some(b'\r') if bytes.get(p + 1).is_none_or(|&b| b == b'\n') => p = (p + 2).min(bytes.len()),
        Some(b',') => return Err(Fault::Count),
        Some(_) => {
            return Err(Fault::Field {
                field: 4,
                start: *pos,
                end: field_end(bytes, p),
                expected: "is not an integer in 0..=255",
            }
            .with_start_of_field(bytes, p));
        }
    }
    *pos = p;
    let [x, y, z, intensity] = values;
    Ok(Some(LidarPoint { x, y, z, intensity, ring }))
}

impl Fault {
    /// Moves a field fault's start back to the beginning of the field containing `p`.
    #[cold]
    fn with_start_of_field(self, bytes: &[u8], p: usize) -> Self {
        match self {
            Fault::Field { field, end, expected, .. } => {
                let start = bytes[..p].iter().rposition(|&b| matches!(b, b',' | b'\n')).map_or(0, |i| i + 1);
                Fault::Field { field, start, end, expected }
            }
            other => other,
        }
    }
}

#[inline]
fn parse_float_field(bytes: &[u8], p: &mut usize, field: usize) -> Result<f32, Fault> {
    skip_blanks(bytes, p);
    let start = *p;
    if let Some((value, used)) = parse_decimal_f32(&bytes[start..]) {
        *p = start + used;
        return Ok(value);
    }
    match fast_float2::parse_partial::<f32, _>(&bytes[start..]) {
        Ok((value, used)) if used > 0 && value.is_finite() => {
            *p = start + used;
            Ok(value)
        }
        _ => Err(Fault::Field { field, start, end: field_end(bytes, start), expected: "is not a finite number" }),
    }
}

/// Exact powers of ten in `f32` (5^10 < 2^24, so up to 1e10 all are exact).
const POW10_F32: [f32; 11] = [1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10];

/// The common case of a RADIATE float (`-0.075989`, `7.6207e-05`): at most 2^24 as the
/// integer of all its digits and a decimal exponent within +-10, where one IEEE multiply or
/// divide of two exactly represented `f32`s is the correctly rounded result (Clinger's fast
/// path; the same one fast-float uses). Returns the value and the bytes used, or `None` for
/// anything else (then fast-float parses it).
#[inline]
fn parse_decimal_f32(s: &[u8]) -> Option<(f32, usize)> {
    let mut i = 0;
    let negative = match s.first() {
        Some(b'-') => {
            i = 1;
            true
        }
        Some(b'+') => {
            i = 1;
            false
        }
        _ => false,
    };
    let mut mantissa: u64 = 0;
    let mut n_digits = 0u32;
    while let Some(&b) = s.get(i) {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            break;
        }
        mantissa = mantissa.wrapping_mul(10).wrapping_add(d as u64);
        n_digits += 1;
        i += 1;
    }
    let mut exponent: i32 = 0;
    if s.get(i) == Some(&b'.') {
        i += 1;
        while let Some(&b) = s.get(i) {
            let d = b.wrapping_sub(b'0');
            if d > 9 {
                break;
            }
            mantissa = mantissa.wrapping_mul(10).wrapping_add(d as u64);
            n_digits += 1;
            exponent -= 1;
            i += 1;
        }
    }
    if n_digits == 0 || n_digits > 18 || mantissa > (1 << 24) {
        return None;
    }
    if matches!(s.get(i), Some(b'e' | b'E')) {
        i += 1;
        let exp_negative = match s.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let mut exp_value: i32 = 0;
        let exp_start = i;
        while let Some(&b) = s.get(i) {
            let d = b.wrapping_sub(b'0');
            if d > 9 || i - exp_start >= 4 {
                break;
            }
            exp_value = exp_value * 10 + d as i32;
            i += 1;
        }
        if i == exp_start || s.get(i).is_some_and(u8::is_ascii_digit) {
            return None;
        }
        exponent += if exp_negative { -exp_value } else { exp_value };
    }
    if !(-10..=10).contains(&exponent) {
        return None;
    }
    let m = mantissa as f32;
    let magnitude = if exponent < 0 { m / POW10_F32[(-exponent) as usize] } else { m * POW10_F32[exponent as usize] };
    Some((if negative { -magnitude } else { magnitude }, i))
}

#[inline]
fn expect_comma(bytes: &[u8], p: &mut usize) -> Result<(), Fault> {
    skip_blanks(bytes, p);
    match bytes.get(*p) {
        Some(b',') => {
            *p += 1;
            Ok(())
        }
        None | Some(b'\n' | b'\r') => Err(Fault::Count),
        Some(_) => {
            // Junk right after a number, e.g. `1.5x`: the field is malformed.
            let field = count_commas_before(bytes, *p);
            Err(Fault::Field { field, start: 0, end: field_end(bytes, *p), expected: "is not a finite number" }
                .with_start_of_field(bytes, *p))
        }
    }
}

/// 0-based index of the field containing `p` on its line.
#[cold]
fn count_commas_before(bytes: &[u8], p: usize) -> usize {
    let line_start = bytes[..p].iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    bytes[line_start..p].iter().filter(|&&b| b == b',').count().min(4)
}

#[inline]
fn parse_ring(bytes: &[u8], p: &mut usize) -> Result<u8, Fault> {
    skip_blanks(bytes, p);
    let start = *p;
    let mut value: u32 = 0;
    let mut q = start;
    while q < bytes.len() && bytes[q].is_ascii_digit() && q - start < 4 {
        value = value * 10 + (bytes[q] - b'0') as u32;
        q += 1;
    }
    let ends_here = bytes.get(q).is_none_or(|&b| matches!(b, b'\n' | b'\r' | b',' | b' ' | b'\t'));
    if q > start && ends_here && value <= 255 {
        *p = q;
        return Ok(value as u8);
    }
    ring_slow(bytes, p, start)
}

/// The ring written as a float (`17.0`, `1.7e1`): accepted when it is an integer in 0..=255.
#[cold]
fn ring_slow(bytes: &[u8], p: &mut usize, start: usize) -> Result<u8, Fault> {
    let fault =
        Fault::Field { field: 4, start, end: field_end(bytes, start), expected: "is not an integer in 0..=255" };
    match fast_float2::parse_partial::<f64, _>(&bytes[start..]) {
        Ok((value, used)) if used > 0 && value.fract() == 0.0 && (0.0..=255.0).contains(&value) => {
            *p = start + used;
            Ok(value as u8)
        }
        _ => Err(fault),
    }
}

/// The straightforward parser (`str::lines`, `split(',')`, `str::parse::<f32>`), kept as the
/// reference the fast parser is tested and benchmarked against. Same accepted language on
/// well-formed input; errors are less precise.
pub fn parse_lidar_csv_naive(bytes: &[u8], path: &Path) -> Result<Vec<LidarPoint>> {
    let text = std::str::from_utf8(bytes).map_err(|e| Error::LidarFieldCount {
        path: path.to_path_buf(),
        line: 0,
        found: 0,
        text: e.to_string(),
    })?;
    let mut points = Vec::new();
    for (index, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 5 {
            return Err(Error::LidarFieldCount {
                path: path.to_path_buf(),
                line: index + 1,
                found: fields.len(),
                text: line.to_string(),
            });
        }
        let mut values = [0f32; 5];
        for (field, (value, text)) in values.iter_mut().zip(&fields).enumerate() {
            *value = text.parse::<f32>().map_err(|_| Error::LidarField {
                path: path.to_path_buf(),
                line: index + 1,
                field: field + 1,
                name: FIELD_NAMES[field],
                expected: "is not a finite number",
                text: text.to_string(),
            })?;
        }
        for field in 0..3 {
            if values[field].abs() > MAX_COORD_M {
                return Err(Error::LidarField {
                    path: path.to_path_buf(),
                    line: index + 1,
                    field: field + 1,
                    name: FIELD_NAMES[field],
                    expected: BEYOND_RANGE,
                    text: fields[field].to_string(),
                });
            }
        }
        let [x, y, z, intensity, ring] = values;
        points.push(LidarPoint { x, y, z, intensity, ring: ring as u8 });
    }
    Ok(points)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<LidarPoint>> {
        parse_lidar_csv(text.as_bytes(), Path::new("velo_lidar/000001.csv"))
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    fn pt(x: f32, y: f32, z: f32, intensity: f32, ring: u8) -> LidarPoint {
        LidarPoint { x, y, z, intensity, ring }
    }

    #[test]
    fn keeps_first_line_and_reads_exponents() {
        // Lines from RADIATE tiny_foggy velo_lidar/000001.csv and 000003.csv.
        let points = parse("-0.45903,-0.28572,-0.075989,0,17\n0.43591,7.6207e-05,-0.24492,5,1\n").unwrap();
        assert_eq!(points, vec![pt(-0.45903, -0.28572, -0.075989, 0.0, 17), pt(0.43591, 7.6207e-05, -0.24492, 5.0, 1)]);
    }

    #[test]
    fn tolerates_crlf_blank_lines_spaces_and_no_final_newline() {
        let points = parse("1,2,3,4,5\r\n\r\n 1.5 , -2e1,3E-1,\t4 ,31\n\n6,7,8,9,10.0").unwrap();
        assert_eq!(points, vec![pt(1.0, 2.0, 3.0, 4.0, 5), pt(1.5, -20.0, 0.3, 4.0, 31), pt(6.0, 7.0, 8.0, 9.0, 10)]);
        assert!(parse("").unwrap().is_empty());
    }

    #[test]
    fn bad_field_names_line_and_field() {
        assert_eq!(
            err("1,2,3,4,5\n1,2,abc,4,5\n"),
            "velo_lidar/000001.csv:2: field 3 (z) is not a finite number: \"abc\""
        );
        assert_eq!(err("1,2x,3,4,5\n"), "velo_lidar/000001.csv:1: field 2 (y) is not a finite number: \"2x\"");
        assert_eq!(
            err("1,2,3,4,5\n\n1,2,3,4,300\n"),
            "velo_lidar/000001.csv:3: field 5 (ring) is not an integer in 0..=255: \"300\""
        );
        assert_eq!(
            err("1,2,3,4,1.5\n"),
            "velo_lidar/000001.csv:1: field 5 (ring) is not an integer in 0..=255: \"1.5\""
        );
        assert_eq!(err("1,2,3,4,5q\n"), "velo_lidar/000001.csv:1: field 5 (ring) is not an integer in 0..=255: \"5q\"");
        assert_eq!(
            err("1,2,3,inf,5\n"),
            "velo_lidar/000001.csv:1: field 4 (intensity) is not a finite number: \"inf\""
        );
        assert_eq!(err("1,,3,4,5\n"), "velo_lidar/000001.csv:1: field 2 (y) is not a finite number: \"\"");
    }

    #[test]
    fn wrong_field_count_is_named() {
        assert_eq!(
            err("1,2,3,4\n"),
            "velo_lidar/000001.csv:1: expected 5 comma-separated fields (x,y,z,intensity,ring), found 4: \"1,2,3,4\""
        );
        assert_eq!(
            err("1,2,3,4,5,6\r\n"),
            "velo_lidar/000001.csv:1: expected 5 comma-separated fields (x,y,z,intensity,ring), found 6: \"1,2,3,4,5,6\""
        );
    }

    #[test]
    fn an_overlong_ring_is_an_error_not_an_overflow() {
        // Found by the fuzz campaign: a ring of 4294967296 overflowed the fast path in debug.
        let e = err("1,2,3,4,4294967296\n");
        assert!(e.contains("velo_lidar/000001.csv:1") && e.contains("ring"), "{e}");
        assert!(parse_strict_line(b"1,2,3,4,99999999999999999999\n").is_none());
    }

    #[test]
    fn decimal_fast_path_matches_std_parse() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut checked = 0;
        for _ in 0..200_000 {
            let int_part: u32 = rng.random_range(0..2000);
            let frac_digits = rng.random_range(0..8usize);
            let frac: u64 = rng.random_range(0..10u64.pow(frac_digits as u32));
            let sign = if rng.random_bool(0.5) { "-" } else { "" };
            let mut text = if frac_digits == 0 {
                format!("{sign}{int_part}")
            } else {
                format!("{sign}{int_part}.{frac:0frac_digits$}")
            };
            if rng.random_bool(0.3) {
                text.push_str(&format!("e{}", rng.random_range(-9..=9)));
            }
            let expected: f32 = text.parse().unwrap();
            if let Some((value, used)) = parse_decimal_f32(text.as_bytes()) {
                assert_eq!(used, text.len(), "{text}");
                assert_eq!(value.to_bits(), expected.to_bits(), "{text}");
                checked += 1;
            }
            let (value, _) = fast_float2::parse_partial::<f32, _>(text.as_bytes()).unwrap();
            assert_eq!(value.to_bits(), expected.to_bits(), "{text}");
        }
        assert!(checked > 100_000, "fast path taken only {checked} times");
        // Outside the fast path: too many digits or a large exponent go to fast-float.
        assert_eq!(parse_decimal_f32(b"123456789.123"), None);
        assert_eq!(parse_decimal_f32(b"12345678901234567890,1"), None);
        assert_eq!(parse_decimal_f32(b"0.00000000000000000001"), None);
        assert_eq!(parse_decimal_f32(b"00000000000000012.5,0,0"), Some((12.5, 19)));
        assert_eq!(parse_decimal_f32(b"16777216,"), Some((16777216.0, 8)));
        assert_eq!(parse_decimal_f32(b"16777217,"), None);
        // More digits than u64 holds: no overflow panic, fast-float takes it.
        assert_eq!(parse_decimal_f32(b"9999999999999999999999999.5"), None);
        assert_eq!(parse("0,0,0,9999999999999999999999999.5,0\n").unwrap()[0].intensity, 1e25);
        assert_eq!(parse_decimal_f32(b"1e-20"), None);
        assert_eq!(parse_decimal_f32(b"1e"), None);
        assert_eq!(parse("1e-20,3,4,123456789.123,5\n").unwrap()[0], pt(1e-20, 3.0, 4.0, 123456789.123, 5));
    }

    #[test]
    fn naive_parser_agrees_on_real_lines() {
        let text = "-0.45903,-0.28572,-0.075989,0,17\n0.4503,-7.8593e-05,-0.23943,10,2\n12.25,-3.5,0.125,255,31\n";
        let fast = parse(text).unwrap();
        let naive = parse_lidar_csv_naive(text.as_bytes(), Path::new("x.csv")).unwrap();
        assert_eq!(fast, naive);
    }

    #[test]
    fn coordinates_beyond_the_sensor_are_errors_in_both_parsers() {
        assert_eq!(
            err("1,2,3,4,5\n1e38,2,3,4,5\n"),
            "velo_lidar/000001.csv:2: field 1 (x) is beyond 1000 m, not a Lidar return: \"1e38\""
        );
        assert!(parse("999.5,-999.5,12,4,5\n").is_ok());
        let naive = parse_lidar_csv_naive(b"0,0,-2000,1,2\n", Path::new("a.csv")).unwrap_err().to_string();
        assert!(naive.contains("field 3 (z) is beyond 1000 m"), "{naive}");
    }
}
