//! Frames as PNG files: an 8-bit RGB colour image and a 16-bit greyscale depth image of
//! the same size, depth in the frame's depth units (usually millimetres).
//!
//! This is the on-disk format of `hpsg camera replay --dir DIR`: a directory of pairs
//! `NAME.color.png` + `NAME.depth.png`, replayed in lexicographic order of `NAME`.

use crate::frame::{FrameHeader, MAX_HEIGHT, MAX_WIDTH, RgbdFrame};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Errors reading or writing frame PNGs, always naming the file.
#[derive(Debug, thiserror::Error)]
pub enum FramePngError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a readable PNG: {source}")]
    Decode { path: PathBuf, source: png::DecodingError },
    #[error("{path}: cannot write PNG: {source}")]
    Encode { path: PathBuf, source: png::EncodingError },
    #[error("{path}: expected {expected}, found {found}")]
    Format { path: PathBuf, expected: &'static str, found: String },
    #[error("{path}: {width}x{height} exceeds the frame capacity {MAX_WIDTH}x{MAX_HEIGHT}")]
    TooLarge { path: PathBuf, width: u32, height: u32 },
    #[error(
        "colour {color_w}x{color_h} and depth {depth_w}x{depth_h} differ: the contract needs registered images of one size"
    )]
    SizeMismatch { color_w: u32, color_h: u32, depth_w: u32, depth_h: u32 },
    #[error("{dir}: no NAME.color.png + NAME.depth.png pairs found")]
    EmptyDir { dir: PathBuf },
}

fn decode(path: &Path) -> Result<(png::OutputInfo, Vec<u8>), FramePngError> {
    let file = File::open(path).map_err(|source| FramePngError::Io { path: path.into(), source })?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::IDENTITY);
    let mut reader = dec.read_info().map_err(|source| FramePngError::Decode { path: path.into(), source })?;
    let size = reader.output_buffer_size().ok_or_else(|| FramePngError::Format {
        path: path.into(),
        expected: "an image that fits in memory",
        found: format!("{}x{}", reader.info().width, reader.info().height),
    })?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(|source| FramePngError::Decode { path: path.into(), source })?;
    buf.truncate(info.buffer_size());
    if info.width as usize > MAX_WIDTH || info.height as usize > MAX_HEIGHT {
        return Err(FramePngError::TooLarge { path: path.into(), width: info.width, height: info.height });
    }
    Ok((info, buf))
}

/// Colour image: RGB8 (RGBA8 is accepted, alpha dropped). Returns (width, height, rgb).
pub fn read_color_png(path: &Path) -> Result<(u32, u32, Vec<u8>), FramePngError> {
    let (info, buf) = decode(path)?;
    let rgb = match (info.color_type, info.bit_depth) {
        (png::ColorType::Rgb, png::BitDepth::Eight) => buf,
        (png::ColorType::Rgba, png::BitDepth::Eight) => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        (ct, bd) => {
            return Err(FramePngError::Format {
                path: path.into(),
                expected: "8-bit RGB",
                found: format!("{ct:?} {bd:?}"),
            });
        }
    };
    Ok((info.width, info.height, rgb))
}

/// Depth image: 16-bit greyscale (PNG stores big-endian). Returns (width, height, depth).
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>), FramePngError> {
    let (info, buf) = decode(path)?;
    if (info.color_type, info.bit_depth) != (png::ColorType::Grayscale, png::BitDepth::Sixteen) {
        return Err(FramePngError::Format {
            path: path.into(),
            expected: "16-bit greyscale depth",
            found: format!("{:?} {:?}", info.color_type, info.bit_depth),
        });
    }
    let depth = buf.chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect();
    Ok((info.width, info.height, depth))
}

/// An RGB-D pair loaded from disk, ready to be copied into a frame.
#[derive(Debug, Clone)]
pub struct FramePair {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub color: Vec<u8>,
    pub depth: Vec<u16>,
}

impl FramePair {
    /// Load `NAME.color.png` and `NAME.depth.png` from `dir`.
    pub fn load(dir: &Path, name: &str) -> Result<Self, FramePngError> {
        let (cw, ch, color) = read_color_png(&dir.join(format!("{name}.color.png")))?;
        let (dw, dh, depth) = read_depth_png(&dir.join(format!("{name}.depth.png")))?;
        if (cw, ch) != (dw, dh) {
            return Err(FramePngError::SizeMismatch { color_w: cw, color_h: ch, depth_w: dw, depth_h: dh });
        }
        Ok(Self { name: name.to_owned(), width: cw, height: ch, color, depth })
    }

    /// Copy into `frame`, setting the size fields of a fresh header (sequence and time
    /// are the publisher's business).
    pub fn write_into(&self, frame: &mut RgbdFrame, header: FrameHeader) {
        frame.header = FrameHeader { width: self.width, height: self.height, ..header };
        frame.color_used_mut().copy_from_slice(&self.color);
        frame.depth_used_mut().copy_from_slice(&self.depth);
    }
}

/// Names of all complete pairs in `dir`, sorted.
pub fn list_pairs(dir: &Path) -> Result<Vec<String>, FramePngError> {
    let rd = std::fs::read_dir(dir).map_err(|source| FramePngError::Io { path: dir.into(), source })?;
    let mut names = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|source| FramePngError::Io { path: dir.into(), source })?;
        let file = entry.file_name().to_string_lossy().into_owned();
        if let Some(name) = file.strip_suffix(".color.png")
            && dir.join(format!("{name}.depth.png")).is_file()
        {
            names.push(name.to_owned());
        }
    }
    names.sort();
    if names.is_empty() {
        return Err(FramePngError::EmptyDir { dir: dir.into() });
    }
    Ok(names)
}

fn encoder(
    path: &Path,
    w: u32,
    h: u32,
    ct: png::ColorType,
    bd: png::BitDepth,
) -> Result<png::Writer<BufWriter<File>>, FramePngError> {
    let file = File::create(path).map_err(|source| FramePngError::Io { path: path.into(), source })?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w, h);
    enc.set_color(ct);
    enc.set_depth(bd);
    enc.write_header().map_err(|source| FramePngError::Encode { path: path.into(), source })
}

/// Write an 8-bit RGB PNG.
pub fn write_color_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), FramePngError> {
    let mut w = encoder(path, width, height, png::ColorType::Rgb, png::BitDepth::Eight)?;
    w.write_image_data(rgb).map_err(|source| FramePngError::Encode { path: path.into(), source })
}

/// Write a 16-bit greyscale depth PNG.
pub fn write_depth_png(path: &Path, width: u32, height: u32, depth: &[u16]) -> Result<(), FramePngError> {
    let mut w = encoder(path, width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen)?;
    let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_be_bytes()).collect();
    w.write_image_data(&bytes).map_err(|source| FramePngError::Encode { path: path.into(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_round_trips_through_png() {
        let dir = std::env::temp_dir().join(format!("hpsg-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (w, h) = (7u32, 5u32);
        let color: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 256) as u8).collect();
        let depth: Vec<u16> = (0..w * h).map(|i| (i * 1000 + 3) as u16).collect();
        write_color_png(&dir.join("000001.color.png"), w, h, &color).unwrap();
        write_depth_png(&dir.join("000001.depth.png"), w, h, &depth).unwrap();
        std::fs::write(dir.join("lonely.color.png"), b"x").unwrap();
        assert_eq!(list_pairs(&dir).unwrap(), vec!["000001".to_string()]);
        let pair = FramePair::load(&dir, "000001").unwrap();
        assert_eq!((pair.width, pair.height), (w, h));
        assert_eq!(pair.color, color);
        assert_eq!(pair.depth, depth);
        // A colour image where depth belongs is refused with the file's name.
        write_color_png(&dir.join("bad.depth.png"), w, h, &color).unwrap();
        write_color_png(&dir.join("bad.color.png"), w, h, &color).unwrap();
        let err = FramePair::load(&dir, "bad").unwrap_err().to_string();
        assert!(err.contains("bad.depth.png") && err.contains("16-bit"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
