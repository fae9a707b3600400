//! The picture routes' parameters: an integer state id, a candidate index and a picture
//! kind from a fixed set. Nothing from the URL reaches the file system: the three
//! segments are parsed into a [`Picture`] enum, and the store builds the file's path from
//! the state's row (see [`hpsg_prefs::pictures`]).
//!
//! * `/picture/{state}/{candidate}/{kind}`: kind `before` (the grasp drawn on the
//!   heightmap), `after` (the heightmap after the attempt) or `front` (the front-view
//!   strip), candidate `0` to `3`;
//! * `/heightmap/{state}/{kind}`: kind `color` or `height`.

use hpsg_prefs::CANDIDATES;
use hpsg_prefs::pictures::Picture;

use crate::error::{LabelError, LabelResult};

/// The candidate picture kinds, as the URL names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::EnumString, strum::IntoStaticStr, strum::EnumIter)]
#[strum(serialize_all = "snake_case")]
pub enum CandidateView {
    Before,
    After,
    Front,
}

/// The state's own heightmaps, as the URL names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::EnumString, strum::IntoStaticStr, strum::EnumIter)]
#[strum(serialize_all = "snake_case")]
pub enum HeightmapView {
    Color,
    Height,
}

/// A state id segment: a positive integer, else 400.
pub fn parse_state(segment: &str) -> LabelResult<i64> {
    segment
        .parse::<i64>()
        .ok()
        .filter(|&id| id > 0)
        .ok_or_else(|| LabelError::BadRequest(format!("state id {:?} is not a positive integer", clip(segment))))
}

/// A candidate picture from its segments: out-of-range candidates and unknown kinds are
/// 404 (no such picture), a non-integer candidate 400.
pub fn candidate_picture(candidate: &str, kind: &str) -> LabelResult<Picture> {
    let index: usize = candidate
        .parse()
        .map_err(|_| LabelError::BadRequest(format!("candidate {:?} is not an index", clip(candidate))))?;
    if index >= CANDIDATES {
        return Err(LabelError::NotFound(format!("no candidate {index}: candidates are 0 to {}", CANDIDATES - 1)));
    }
    let view: CandidateView = kind
        .parse()
        .map_err(|_| LabelError::NotFound(format!("no picture kind {:?}: before, after or front", clip(kind))))?;
    Ok(match view {
        CandidateView::Before => Picture::Before(index),
        CandidateView::After => Picture::After(index),
        CandidateView::Front => Picture::Front(index),
    })
}

/// A heightmap picture from its segment (unknown kinds are 404).
pub fn heightmap_picture(kind: &str) -> LabelResult<Picture> {
    let view: HeightmapView = kind
        .parse()
        .map_err(|_| LabelError::NotFound(format!("no heightmap kind {:?}: color or height", clip(kind))))?;
    Ok(match view {
        HeightmapView::Color => Picture::HeightmapColor,
        HeightmapView::Height => Picture::HeightmapDepth,
    })
}

/// The first 40 characters of a segment, for an error message.
fn clip(s: &str) -> String {
    s.chars().take(40).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_parse_into_pictures_only() {
        assert_eq!(parse_state("12").unwrap(), 12);
        for bad in ["0", "-1", "..", "1.5", "%2e%2e", "/etc/passwd", "", "99999999999999999999"] {
            assert_eq!(parse_state(bad).unwrap_err().status(), 400, "{bad}");
        }
        assert_eq!(candidate_picture("3", "front").unwrap(), Picture::Front(3));
        assert_eq!(candidate_picture("0", "before").unwrap(), Picture::Before(0));
        assert_eq!(candidate_picture("4", "before").unwrap_err().status(), 404);
        assert_eq!(candidate_picture("x", "before").unwrap_err().status(), 400);
        for bad in ["..", "Before", "c0-before.png", "../../etc/passwd", ""] {
            assert_eq!(candidate_picture("0", bad).unwrap_err().status(), 404, "{bad}");
        }
        assert_eq!(heightmap_picture("height").unwrap(), Picture::HeightmapDepth);
        assert_eq!(heightmap_picture("depth.png").unwrap_err().status(), 404);
    }
}
