//! Reading the small text files a cell is configured by (cell and calibration TOML) with a
//! size bound, so that a wrong path (a log, a model, /dev/zero) is refused with its size
//! instead of being read into memory and parsed.

use std::io::Read;
use std::path::Path;

/// Largest configuration file accepted: 1 MiB (the shipped ones are a few KiB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads `path` as UTF-8 text of at most `max_bytes`; a larger file is an
/// `InvalidData` error stating both sizes.
pub fn read_bounded(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    let file = std::fs::File::open(path)?;
    let mut text = String::new();
    let read = file.take(max_bytes + 1).read_to_string(&mut text)?;
    if read as u64 > max_bytes {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("more than {max_bytes} bytes: not a configuration file"),
        ));
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_files_are_read_and_large_ones_refused_with_the_bound() {
        let dir = tempfile::tempdir().unwrap();
        let ok = dir.path().join("ok.toml");
        std::fs::write(&ok, "version = 1\n").unwrap();
        assert_eq!(read_bounded(&ok, 64).unwrap(), "version = 1\n");
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; 65]).unwrap();
        let e = read_bounded(&big, 64).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("more than 64 bytes"), "{e}");
        assert_eq!(read_bounded(Path::new("/dev/zero"), 64).unwrap_err().kind(), std::io::ErrorKind::InvalidData);
        let bin = dir.path().join("bin.toml");
        std::fs::write(&bin, [0xff, 0xfe, 0x00]).unwrap();
        assert_eq!(read_bounded(&bin, 64).unwrap_err().kind(), std::io::ErrorKind::InvalidData);
    }
}
