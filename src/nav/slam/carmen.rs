//! CARMEN log reading (the format of the classic 2D laser SLAM datasets: Intel, FR079, MIT
//! CSAIL, ACES).
//!
//! Lines used:
//! - `FLASER n r1 .. rn x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp`
//!   — a front laser scan with the robot's odometry pose at the scan. The first pose (`x y
//!   theta`) is the laser's pose from whatever produced the log and is ignored; `odom_*` is
//!   what a SLAM front end may use.
//! - `ODOM x y theta tv rv accel ipc_timestamp ipc_hostname logger_timestamp` — checked for
//!   well-formedness and kept, but scans carry their own odometry.
//!
//! Other tags (`PARAM`, `TRUEPOS`, `RAWLASER*`, `ROBOTLASER*`, `NMEA`, ...) and `#` comments are
//! skipped. The FLASER field of view is 180 deg starting at -90 deg (CARMEN's front laser
//! convention); with 181 or 361 beams the end beams sit on ±90 deg, otherwise the step is
//! 180 deg / n (as gmapping's CARMEN reader assumes).

use super::odometry::WheelGeometry;
use super::scan::Scan;
use super::system::{SlamParams, SlamSystem};
use super::{ParseError, SlamError};
use crate::nav::geom::Pose2;

/// One front laser scan.
#[derive(Debug, Clone, PartialEq)]
pub struct CarmenScan {
    pub line: usize,
    pub stamp_s: f64,
    pub ranges_m: Vec<f64>,
    pub angle_min_rad: f64,
    pub angle_step_rad: f64,
    /// Odometry pose of the robot at the scan (`odom_from_base`).
    pub odom: Pose2,
}

/// One odometry record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarmenOdom {
    pub line: usize,
    pub stamp_s: f64,
    pub odom: Pose2,
    pub linear_mps: f64,
    pub angular_radps: f64,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct CarmenLog {
    pub scans: Vec<CarmenScan>,
    pub odometry: Vec<CarmenOdom>,
}

fn number(t: Option<&&str>, line: usize, tag: &str, what: &str) -> Result<f64, ParseError> {
    let t = t.ok_or_else(|| ParseError::new(line, format!("{tag}: line ends before {what}")))?;
    let v: f64 = t
        .parse()
        .map_err(|_| ParseError::new(line, format!("{tag} {what}: `{t}` is not a number")))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ParseError::new(line, format!("{tag} {what}: `{t}` is not finite")))
    }
}

/// Parses a CARMEN log. Errors name the 1-based line.
pub fn parse_carmen(text: &str) -> Result<CarmenLog, ParseError> {
    let mut log = CarmenLog::default();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let toks: Vec<&str> = l.split_whitespace().collect();
        match toks[0] {
            "FLASER" => {
                let n_tok = toks
                    .get(1)
                    .ok_or_else(|| ParseError::new(line, "FLASER: missing beam count".into()))?;
                let n: usize = n_tok
                    .parse()
                    .map_err(|_| ParseError::new(line, format!("FLASER beam count `{n_tok}` is not a count")))?;
                if n == 0 || n > 100_000 {
                    return Err(ParseError::new(line, format!("FLASER beam count {n} is out of range")));
                }
                let mut ranges = Vec::with_capacity(n);
                for b in 0..n {
                    let r = number(toks.get(2 + b), line, "FLASER", &format!("range {}", b + 1))?;
                    if r < 0.0 {
                        return Err(ParseError::new(
                            line,
                            format!("FLASER range {} = {r} is negative", b + 1),
                        ));
                    }
                    ranges.push(r);
                }
                let base = 2 + n;
                let field = |o: usize, what: &str| number(toks.get(base + o), line, "FLASER", what);
                let _laser = (field(0, "x")?, field(1, "y")?, field(2, "theta")?);
                let odom = Pose2::new(field(3, "odom_x")?, field(4, "odom_y")?, field(5, "odom_theta")?);
                let stamp_s = field(6, "ipc_timestamp")?;
                let (angle_min_rad, angle_step_rad) = flaser_angles(n);
                log.scans.push(CarmenScan {
                    line,
                    stamp_s,
                    ranges_m: ranges,
                    angle_min_rad,
                    angle_step_rad,
                    odom,
                });
            }
            "ODOM" => {
                let f = |o: usize, what: &str| number(toks.get(1 + o), line, "ODOM", what);
                let odom = Pose2::new(f(0, "x")?, f(1, "y")?, f(2, "theta")?);
                let linear_mps = f(3, "tv")?;
                let angular_radps = f(4, "rv")?;
                let _accel = f(5, "accel")?;
                let stamp_s = f(6, "ipc_timestamp")?;
                log.odometry.push(CarmenOdom {
                    line,
                    stamp_s,
                    odom,
                    linear_mps,
                    angular_radps,
                });
            }
            _ => {}
        }
    }
    Ok(log)
}

/// The first beam's angle and the angular step of a FLASER scan with `n` beams.
pub fn flaser_angles(n: usize) -> (f64, f64) {
    let pi = std::f64::consts::PI;
    let step = if n == 181 || n == 361 {
        pi / (n - 1) as f64
    } else {
        pi / n as f64
    };
    (-pi / 2.0, step)
}

/// How the offline front door treats a laser log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserSetup {
    /// The laser's pose on the robot.
    pub base_from_laser: Pose2,
    /// Ranges below this are dropped, meters.
    pub min_range_m: f64,
    /// Ranges at or above this are free-space misses, meters (CARMEN logs mark no-return beams
    /// with the sensor's maximum, e.g. 81.9 m on a SICK LMS).
    pub max_range_m: f64,
}

impl Default for LaserSetup {
    fn default() -> Self {
        Self {
            base_from_laser: Pose2::IDENTITY,
            min_range_m: 0.05,
            max_range_m: 20.0,
        }
    }
}

/// The SLAM parameters adjusted for a 2D laser: longer range for the angular step and wider
/// loop-closure search, closures searched inline (offline, nothing to keep responsive).
pub fn laser_params(base: &SlamParams, laser: &LaserSetup) -> SlamParams {
    let mut p = base.clone();
    p.inline_loop_closure = true;
    // A dataset's odometry is poor: track with the matcher, whose motion the edges then carry.
    p.track_with_scan_matching = true;
    p.odometry_sigma_xy_m = 0.02;
    p.odometry_sigma_yaw_rad = 0.01;
    p.matcher.angular_step_range_m = laser.max_range_m.min(10.0);
    // the laser's whole range, less the same margin the depth scan keeps
    p.match_max_range_m = (laser.max_range_m - (base.scan.max_range_m - base.match_max_range_m)).max(0.5);
    p.loop_closure.max_anchor_distance_m = p.loop_closure.max_anchor_distance_m.max(laser.max_range_m.min(15.0));
    p
}

/// Runs the mapping pipeline on every FLASER scan of a log with its own odometry. The
/// result holds one trajectory pose per scan ([`SlamSystem::trajectory`]).
pub fn map_carmen_log(
    log: &CarmenLog,
    params: SlamParams,
    laser: &LaserSetup,
    wheels: WheelGeometry,
) -> Result<SlamSystem, SlamError> {
    let mut sys = SlamSystem::new(params, wheels)?;
    for s in &log.scans {
        let scan = Scan::from_ranges(
            &laser.base_from_laser,
            s.angle_min_rad,
            s.angle_step_rad,
            &s.ranges_m,
            laser.min_range_m,
            laser.max_range_m,
        );
        sys.push_scan(s.stamp_s, s.odom, scan)?;
    }
    sys.finish()?;
    Ok(sys)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_flaser_and_odom() {
        let text = "PARAM robot_front_laser_max 50\nODOM 1.0 2.0 0.5 0.1 0.0 0.0 12.5 host 12.6\nFLASER 3 1.0 2.5 80.0 9 9 9 1.0 2.0 0.5 13.0 host 13.1\n";
        let log = parse_carmen(text).unwrap();
        assert_eq!(log.odometry.len(), 1);
        assert_eq!(log.scans.len(), 1);
        let s = &log.scans[0];
        assert_eq!(s.line, 3);
        assert_eq!(s.ranges_m, vec![1.0, 2.5, 80.0]);
        assert_eq!(s.odom, Pose2::new(1.0, 2.0, 0.5));
        assert_eq!(s.stamp_s, 13.0);
        let (a0, da) = flaser_angles(181);
        assert!((a0 + std::f64::consts::FRAC_PI_2).abs() < 1e-12 && (da - 1f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn malformed_lines_name_their_line_number() {
        let e = parse_carmen("# c\nFLASER 3 1.0 2.0\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().contains("line 2"), "{e}");
        let e = parse_carmen("ODOM 1 2 3 4 5 6 7 h 8\nODOM 1 x 3 4 5 6 7 h 8\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().contains("`x`"), "{e}");
        let e = parse_carmen("\n\n\nFLASER two 1 2\n").unwrap_err();
        assert_eq!(e.line, 4);
        let e = parse_carmen("FLASER 2 1.0 -2.0 0 0 0 0 0 0 1 h 1\n").unwrap_err();
        assert!(e.to_string().contains("negative"), "{e}");
    }
}
