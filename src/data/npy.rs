//! The little of NumPy's `.npy` format that LLFF's `poses_bounds.npy` and
//! Nerfies' `points.npy` need: a 2-D array of floats in C order.
//!
//! Layout (NumPy's format spec, versions 1.0 to 3.0): the magic
//! `\x93NUMPY`, a major and a minor version byte, the header's length
//! (little-endian `u16` in version 1, `u32` in versions 2 and 3), then the
//! header: a Python dict literal `{'descr': '<f8', 'fortran_order': False,
//! 'shape': (20, 17), }` padded with spaces and ended by a newline so the
//! data starts on a 64-byte boundary; then the data, row after row.
//!
//! Read: dtype `f8` or `f4`, either byte order (`<`, `>`, or `=` /`|`
//! taken as little-endian), values returned as `f64`. Refused, with an error
//! naming the file and the header field: other dtypes, Fortran order, a
//! shape that is not 2-D, data shorter or longer than the shape says. A
//! hand-written reader rather than a crate: the `npyz` and `ndarray-npy`
//! crates both pull in a Python-literal parser (`py_literal`, with `pest`
//! and `num-bigint`), much more to build than these hundred lines.

use std::path::Path;

use super::DatasetError;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// A 2-D array read from a `.npy` file: `rows x cols` values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Array2 {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

/// Reads a 2-D float array from the `.npy` file `path`; `what` names it in
/// the error when it is missing.
pub(crate) fn read_2d(path: &Path, what: &str) -> Result<Array2, DatasetError> {
    parse(path, &super::read_bytes(path, what)?)
}

/// Parses the bytes of a `.npy` file (`path` names it in errors).
pub(crate) fn parse(path: &Path, bytes: &[u8]) -> Result<Array2, DatasetError> {
    let size = bytes.len() as u64;
    let truncated = |field: &str, offset: usize, needed: usize| DatasetError::Truncated {
        path: path.to_path_buf(),
        field: field.to_string(),
        offset: offset as u64,
        needed: needed as u64,
        size,
    };
    let invalid = |field: &str, message: String| DatasetError::InvalidValue {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    };
    if bytes.len() < 8 {
        return Err(truncated("magic and version", 0, 8));
    }
    if &bytes[..6] != MAGIC {
        return Err(invalid(
            "magic",
            "the file does not start with \\x93NUMPY: it is not a .npy file".into(),
        ));
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => {
            if bytes.len() < 10 {
                return Err(truncated("header length", 8, 2));
            }
            (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
        }
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(truncated("header length", 8, 4));
            }
            let n = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (n as usize, 12)
        }
        v => {
            return Err(invalid(
                "version",
                format!(
                    "format version {v}.{} is not one of 1.0, 2.0, 3.0",
                    bytes[7]
                ),
            ))
        }
    };
    if bytes.len() < start + header_len {
        return Err(truncated("header", start, header_len));
    }
    let header = std::str::from_utf8(&bytes[start..start + header_len])
        .map_err(|_| invalid("header", "is not text".into()))?;
    let descr = dict_value(header, "descr").ok_or_else(|| missing(path, "descr"))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let (little, width) = match descr {
        "<f8" | "=f8" | "|f8" => (true, 8),
        ">f8" => (false, 8),
        "<f4" | "=f4" | "|f4" => (true, 4),
        ">f4" => (false, 4),
        other => {
            return Err(invalid(
                "descr",
                format!("dtype '{other}' is not a float array (LLFF writes float64, '<f8')"),
            ))
        }
    };
    let fortran =
        dict_value(header, "fortran_order").ok_or_else(|| missing(path, "fortran_order"))?;
    match fortran {
        "False" => {}
        "True" => {
            return Err(invalid(
                "fortran_order",
                "the array is in Fortran (column-major) order; save it in C order \
                 (np.save(path, np.ascontiguousarray(a)))"
                    .into(),
            ))
        }
        other => {
            return Err(invalid(
                "fortran_order",
                format!("'{other}' is not True or False"),
            ))
        }
    }
    let shape_text = dict_value(header, "shape").ok_or_else(|| missing(path, "shape"))?;
    let dims: Vec<usize> = shape_text
        .trim_start_matches('(')
        .trim_end_matches(')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| invalid("shape", format!("{shape_text} is not a tuple of sizes")))?;
    let [rows, cols] = dims[..] else {
        return Err(invalid(
            "shape",
            format!("{shape_text} is not 2-D (rows, columns)"),
        ));
    };
    let data_start = start + header_len;
    let count = rows
        .checked_mul(cols)
        .and_then(|n| n.checked_mul(width))
        .ok_or_else(|| invalid("shape", format!("{shape_text} is too large")))?;
    let have = bytes.len() - data_start;
    if have < count {
        return Err(truncated(
            &format!("data ({rows} x {cols} {descr})"),
            data_start,
            count,
        ));
    }
    if have > count {
        return Err(invalid(
            "data",
            format!(
                "{} bytes follow the {rows} x {cols} {descr} values the header announces",
                have - count
            ),
        ));
    }
    let body = &bytes[data_start..];
    let data = body
        .chunks_exact(width)
        .map(|c| match (width, little) {
            (8, true) => f64::from_le_bytes(c.try_into().expect("8 bytes")),
            (8, false) => f64::from_be_bytes(c.try_into().expect("8 bytes")),
            (_, true) => f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64,
            (_, false) => f32::from_be_bytes(c.try_into().expect("4 bytes")) as f64,
        })
        .collect();
    Ok(Array2 { rows, cols, data })
}

fn missing(path: &Path, key: &str) -> DatasetError {
    DatasetError::MissingField {
        path: path.to_path_buf(),
        field: format!("header.{key}"),
        hint: " (a .npy header names descr, fortran_order and shape)".into(),
    }
}

/// The text of `key`'s value in the header's dict literal: up to the next
/// comma outside parentheses, trimmed.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let mut at = None;
    for q in ['\'', '"'] {
        if let Some(i) = header.find(&format!("{q}{key}{q}")) {
            at = Some(i + key.len() + 2);
            break;
        }
    }
    let rest = header[at?..].trim_start().strip_prefix(':')?.trim_start();
    let mut depth = 0i32;
    for (i, c) in rest.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => {
                depth -= 1;
                if depth == 0 {
                    return Some(rest[..=i].trim());
                }
            }
            ',' | '}' if depth == 0 => return Some(rest[..i].trim()),
            _ => {}
        }
    }
    None
}

/// Reads a `[P, 3]` float array of points (`what` names the file in
/// errors): a wrong shape or a non-finite coordinate is an error naming the
/// file and the field (`shape`, `data[row][column]`).
pub(crate) fn read_points(path: &Path, what: &str) -> Result<Vec<glam::Vec3>, DatasetError> {
    let a = read_2d(path, what)?;
    if a.cols != 3 {
        return Err(DatasetError::InvalidValue {
            path: path.to_path_buf(),
            field: "shape".into(),
            message: format!(
                "({}, {}) is not (P, 3): {what} holds one x, y, z point per row",
                a.rows, a.cols
            ),
        });
    }
    a.data
        .chunks_exact(3)
        .enumerate()
        .map(|(r, c)| {
            if let Some(k) = c.iter().position(|x| !x.is_finite()) {
                return Err(DatasetError::NonFinite {
                    path: path.to_path_buf(),
                    field: "data".into(),
                    row: r,
                    column: k,
                    value: c[k].to_string(),
                });
            }
            Ok(glam::Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32))
        })
        .collect()
}

/// A version 1.0 `.npy` file of the `rows x cols` float64 array `data`
/// (row-major, little-endian).
pub(crate) fn encode_f64_2d(rows: usize, cols: usize, data: &[f64]) -> Vec<u8> {
    encode_2d("<f8", rows, cols, data.iter().flat_map(|x| x.to_le_bytes()))
}

/// A version 1.0 `.npy` file of the `rows x cols` float32 array `data`
/// (row-major, little-endian: NumPy's `'<f4'`).
pub(crate) fn encode_f32_2d(rows: usize, cols: usize, data: &[f32]) -> Vec<u8> {
    assert_eq!(data.len(), rows * cols, "npy: data length");
    encode_2d("<f4", rows, cols, data.iter().flat_map(|x| x.to_le_bytes()))
}

/// The header of a `rows x cols` array of dtype `descr`, then `bytes`.
fn encode_2d(descr: &str, rows: usize, cols: usize, bytes: impl Iterator<Item = u8>) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Pad so that magic (6) + version (2) + length (2) + header ends on a
    // 64-byte boundary, the newline last.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + rows * cols * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(bytes);
    assert_eq!(
        out.len() - 10 - header.len(),
        rows * cols * if descr == "<f8" { 8 } else { 4 },
        "npy: data length"
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_then_parse_round_trips_and_aligns() {
        let data: Vec<f64> = (0..34).map(|i| i as f64 * 0.5 - 3.0).collect();
        let bytes = encode_f64_2d(2, 17, &data);
        let header_end = bytes.len() - 34 * 8;
        assert_eq!(header_end % 64, 0);
        assert_eq!(bytes[header_end - 1], b'\n');
        let a = parse(Path::new("x.npy"), &bytes).unwrap();
        assert_eq!((a.rows, a.cols, a.data), (2, 17, data));
    }

    #[test]
    fn f32_points_round_trip() {
        let data: Vec<f32> = (0..12).map(|i| i as f32 * 0.25 - 1.0).collect();
        let bytes = encode_f32_2d(4, 3, &data);
        assert_eq!((bytes.len() - 4 * 3 * 4) % 64, 0);
        let a = parse(Path::new("p.npy"), &bytes).unwrap();
        assert_eq!((a.rows, a.cols), (4, 3));
        let back: Vec<f32> = a.data.iter().map(|&x| x as f32).collect();
        assert_eq!(back, data);
    }

    #[test]
    fn header_values_are_found() {
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (20, 17), }";
        assert_eq!(dict_value(h, "descr"), Some("'<f8'"));
        assert_eq!(dict_value(h, "fortran_order"), Some("False"));
        assert_eq!(dict_value(h, "shape"), Some("(20, 17)"));
        assert_eq!(dict_value(h, "nope"), None);
    }
}
