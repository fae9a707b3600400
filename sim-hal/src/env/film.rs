//! A front-view film of one grasp attempt: a frame at chosen phase boundaries of the
//! primitive, for people judging the attempt (the labelling page's front view).
//!
//! [`Filmed`] wraps the ground-truth observer: when a wanted phase starts it renders the
//! front camera first, then lets the ground truth do its bookkeeping, so the frame shows
//! the cell as the previous phase left it. Rendering reads the physics state only.

use hpsg_hal::grasp::{GraspObserver, GraspPhase};

use crate::camera::SimCamera;

/// The default strip: above the target, at the bottom, closed, lifted.
pub const DEFAULT_FILM_PHASES: [GraspPhase; 4] =
    [GraspPhase::Descend, GraspPhase::Close, GraspPhase::Lift, GraspPhase::Check];

/// One RGB frame of the front camera.
#[derive(Debug, Clone, PartialEq)]
pub struct FilmFrame {
    /// The phase that was about to start.
    pub phase: GraspPhase,
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

/// What to film, and the frames once filmed.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontFilm {
    pub phases: Vec<GraspPhase>,
    pub frames: Vec<FilmFrame>,
    /// The first render error, if any (the attempt itself goes on).
    pub error: Option<String>,
}

impl FrontFilm {
    pub fn new(phases: &[GraspPhase]) -> Self {
        Self { phases: phases.to_vec(), frames: Vec::new(), error: None }
    }

    /// The frames side by side in one RGB strip `(width, height, rgb)`; `None` when no
    /// frame was filmed (the primitive ended before the first wanted phase).
    pub fn strip(&self) -> Option<(u32, u32, Vec<u8>)> {
        let first = self.frames.first()?;
        let (w, h) = (first.width as usize, first.height as usize);
        let frames: Vec<&FilmFrame> =
            self.frames.iter().filter(|f| f.width as usize == w && f.height as usize == h).collect();
        let total_w = w * frames.len();
        let mut rgb = vec![0u8; total_w * h * 3];
        for (k, f) in frames.iter().enumerate() {
            for row in 0..h {
                let dst = (row * total_w + k * w) * 3;
                rgb[dst..dst + w * 3].copy_from_slice(&f.rgb[row * w * 3..(row + 1) * w * 3]);
            }
        }
        Some((total_w as u32, h as u32, rgb))
    }
}

/// The ground-truth observer with a camera on the side (see the module docs).
pub(crate) struct Filmed<'a, O: GraspObserver> {
    pub inner: O,
    pub camera: &'a mut SimCamera,
    pub film: &'a mut FrontFilm,
}

impl<O: GraspObserver> GraspObserver for Filmed<'_, O> {
    fn phase_started(&mut self, phase: GraspPhase) {
        if self.film.phases.contains(&phase) {
            match self.camera.capture_front() {
                Ok((width, height, rgb)) => self.film.frames.push(FilmFrame { phase, width, height, rgb }),
                Err(e) => {
                    self.film.error.get_or_insert_with(|| e.to_string());
                }
            }
        }
        self.inner.phase_started(phase);
    }

    fn finished(&mut self) {
        self.inner.finished();
    }
}
