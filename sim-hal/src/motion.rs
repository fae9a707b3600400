//! Set-point ramps: time-optimal trapezoidal (or triangular) velocity profiles.
//!
//! A step change of a position servo's set-point makes the arm jump at the servo's full
//! torque and flings objects off the table, so every motion is a ramp: the set-point
//! follows `s(t)` from 0 to 1 with bounded speed and acceleration, and the servo also gets
//! the profile's velocity as feed-forward. A joint move scales one profile by the largest
//! joint distance (all joints start and stop together, like `movej`); a linear move uses
//! the slower of the translation and rotation profiles.

/// A 1-D rest-to-rest profile over `distance` with `v_max` and `a_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    distance: f64,
    v_peak: f64,
    accel: f64,
    t_ramp: f64,
    t_cruise: f64,
}

impl Trapezoid {
    /// Profile for `distance >= 0`; `v_max, a_max > 0` (checked by the caller).
    pub fn new(distance: f64, v_max: f64, a_max: f64) -> Self {
        let distance = distance.abs();
        if distance < 1e-12 {
            return Self { distance: 0.0, v_peak: 0.0, accel: a_max, t_ramp: 0.0, t_cruise: 0.0 };
        }
        // Triangular if the speed limit is never reached.
        let v_peak = v_max.min((distance * a_max).sqrt());
        let t_ramp = v_peak / a_max;
        let t_cruise = (distance - v_peak * t_ramp) / v_peak;
        Self { distance, v_peak, accel: a_max, t_ramp, t_cruise: t_cruise.max(0.0) }
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        2.0 * self.t_ramp + self.t_cruise
    }

    /// Distance covered and speed at time `t` (clamped to the profile).
    pub fn at(&self, t: f64) -> (f64, f64) {
        if self.distance == 0.0 {
            return (0.0, 0.0);
        }
        let t = t.clamp(0.0, self.duration());
        if t < self.t_ramp {
            (0.5 * self.accel * t * t, self.accel * t)
        } else if t < self.t_ramp + self.t_cruise {
            let ramp = 0.5 * self.accel * self.t_ramp * self.t_ramp;
            (ramp + self.v_peak * (t - self.t_ramp), self.v_peak)
        } else {
            let td = self.duration() - t;
            (self.distance - 0.5 * self.accel * td * td, self.accel * td)
        }
    }

    /// Normalised progress `s in [0, 1]` and `ds/dt` at time `t`.
    pub fn progress(&self, t: f64) -> (f64, f64) {
        if self.distance == 0.0 {
            return (1.0, 0.0);
        }
        let (d, v) = self.at(t);
        (d / self.distance, v / self.distance)
    }
}

/// The slower of several profiles, used as the shared normalised progress.
pub fn slowest(profiles: &[Trapezoid]) -> Trapezoid {
    profiles.iter().copied().fold(Trapezoid::new(0.0, 1.0, 1.0), |a, b| if b.duration() > a.duration() { b } else { a })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_respects_limits_and_ends_at_rest() {
        for (d, v, a) in [(1.0, 0.5, 2.0), (0.01, 1.0, 1.0), (3.0, 3.0, 0.5), (0.0, 1.0, 1.0)] {
            let p = Trapezoid::new(d, v, a);
            let n = 1000;
            let mut last = 0.0;
            for i in 0..=n {
                let t = p.duration() * i as f64 / n as f64;
                let (x, vel) = p.at(t);
                assert!(vel <= v + 1e-9 && x + 1e-12 >= last);
                last = x;
            }
            let (x, vel) = p.at(p.duration());
            assert!((x - d).abs() < 1e-9 && vel.abs() < 1e-9, "{d} {v} {a}: {x} {vel}");
            assert_eq!(p.progress(p.duration() + 1.0).0, 1.0);
        }
        let tri = Trapezoid::new(0.01, 1.0, 1.0);
        assert!((tri.duration() - 0.2).abs() < 1e-9);
        let trap = Trapezoid::new(1.0, 0.5, 2.0);
        assert!((trap.duration() - (1.0 / 0.5 + 0.5 / 2.0)).abs() < 1e-9);
    }
}
