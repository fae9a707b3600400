//! What every chart of the command line shares: the embedded font, and drawing into an RGB
//! buffer that is written as a PNG.
//!
//! Text is rasterised with `ab_glyph` from the Noto Sans bytes of the `notosans` crate,
//! registered once per process, so no system font is involved.

use anyhow::{Context, anyhow};
use plotters::backend::RGBPixel;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;

/// The font family name the charts ask for.
pub const FONT: &str = "sans-serif";

/// A chart's drawing area.
pub type Area<'a> = DrawingArea<BitMapBackend<'a, RGBPixel>, plotters::coord::Shift>;

fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, notosans::REGULAR_TTF).is_ok());
    if ok { Ok(()) } else { Err(anyhow!("the embedded Noto Sans font does not parse")) }
}

/// Draws a `size` chart with `draw` and writes it to `path` as an 8-bit RGB PNG.
pub fn write_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), Box<dyn std::error::Error>>,
) -> anyhow::Result<()> {
    ensure_font()?;
    let (w, h) = size;
    let mut rgb = vec![0u8; 3 * w as usize * h as usize];
    {
        let backend =
            BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut rgb, (w, h)).map_err(|e| anyhow!("{e}"))?;
        draw(&backend.into_drawing_area()).map_err(|e| anyhow!("{e}"))?;
    }
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(&rgb)?;
    writer.finish()?;
    Ok(())
}
