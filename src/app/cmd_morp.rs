//! `dpoom morp`: run MORP ground segmentation on one 16-bit depth PNG and print the lanes.
//!
//! For trying MORP on real recordings: the PNG holds raw depth units (`--depth-scale` meters per
//! unit, 0.001 for a RealSense), the camera model comes from `--intrinsics` and the mount from
//! the config unless `--camera-height` / `--camera-pitch` override it. `--json` prints
//! `{"lanes": [...]}`, one object per lane, left to right, with `range_m`, `lateral_m`, `row`
//! and `reason` (plus the lane's `offset_m` and `ground_samples`). `--gazebo` runs the
//! original Gazebo pipeline instead (640x480 only) and prints its 7 free heights.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::config::Config;
use crate::nav::depth::{CameraMount, DepthImage, Intrinsics};
use crate::nav::morp::{compat, morp_scan};

#[derive(Debug, Clone, clap::Args)]
pub struct MorpArgs {
    /// 16-bit single-channel depth PNG.
    #[arg(long)]
    pub depth: PathBuf,
    /// Meters per raw depth unit (0.001 for a RealSense D435).
    #[arg(long)]
    pub depth_scale: f64,
    /// Pinhole intrinsics in pixels: FX,FY,CX,CY.
    #[arg(long, value_parser = parse_intrinsics)]
    pub intrinsics: [f64; 4],
    /// Optical centre height above the floor, meters (default: camera.mount_height_m).
    #[arg(long)]
    pub camera_height: Option<f64>,
    /// Downward pitch, radians (default: camera.mount_pitch_down_deg).
    #[arg(long, allow_hyphen_values = true)]
    pub camera_pitch: Option<f64>,
    /// Number of virtual lanes.
    #[arg(long)]
    pub lanes: Option<usize>,
    /// Highest climbable step, millimetres.
    #[arg(long)]
    pub max_step_mm: Option<f64>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Run the original Gazebo pipeline (compatibility mode) instead of native MORP.
    #[arg(long)]
    pub gazebo: bool,
}

fn parse_intrinsics(s: &str) -> Result<[f64; 4], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(format!(
            "expected FX,FY,CX,CY (4 numbers), got {} in {s:?}",
            parts.len()
        ));
    }
    let mut out = [0.0; 4];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .map_err(|e| format!("{p:?} in {s:?} is not a number: {e}"))?;
    }
    Ok(out)
}

/// Reads a 16-bit grayscale PNG into a depth image in meters.
pub fn load_depth_png(path: &Path, depth_scale_m: f64) -> anyhow::Result<DepthImage> {
    if !(depth_scale_m.is_finite() && depth_scale_m > 0.0) {
        bail!("--depth-scale {depth_scale_m} must be a positive number");
    }
    let bytes = std::fs::read(path).with_context(|| format!("cannot read depth image {}", path.display()))?;
    let img = crate::nav::raster::decode(&bytes, &path.display().to_string())?;
    if !img.is_gray16() {
        bail!(
            "depth image {} has {} channel(s) of {} bits, expected 16-bit single-channel (L16)",
            path.display(),
            img.channels,
            if img.max_value == u16::MAX { 16 } else { 8 }
        );
    }
    DepthImage::from_u16(img.width, img.height, &img.samples, depth_scale_m as f32)
        .with_context(|| format!("depth image {}", path.display()))
}

/// Runs the command and writes its report to `out`.
pub fn run_to(args: &MorpArgs, cfg: &Config, out: &mut dyn Write) -> anyhow::Result<()> {
    let depth = load_depth_png(&args.depth, args.depth_scale)?;
    if args.gazebo {
        let lanes = compat::gazebo_lanes(&depth).with_context(|| format!("depth image {}", args.depth.display()))?;
        if args.json {
            writeln!(out, "{}", serde_json::json!({ "gazebo_free_heights": lanes }))?;
        } else {
            writeln!(
                out,
                "gazebo free heights (480 - dead-end row), left to right: {lanes:?}"
            )?;
        }
        return Ok(());
    }
    let [fx, fy, cx, cy] = args.intrinsics;
    let intr = Intrinsics {
        width: depth.width(),
        height: depth.height(),
        fx,
        fy,
        cx,
        cy,
    };
    let mut mount: CameraMount = cfg.camera.mount();
    if let Some(h) = args.camera_height {
        mount.height_m = h;
    }
    if let Some(p) = args.camera_pitch {
        mount.pitch_down_rad = p;
    }
    let mut params = cfg.morp.clone();
    if let Some(n) = args.lanes {
        params.lanes = n;
    }
    if let Some(s) = args.max_step_mm {
        params.max_step_mm = s;
    }
    params.validate()?;
    let result =
        morp_scan(&depth, &intr, &mount, &params).with_context(|| format!("MORP on {}", args.depth.display()))?;
    if args.json {
        serde_json::to_writer(&mut *out, &result)?;
        writeln!(out)?;
    } else {
        writeln!(
            out,
            "{} lanes, step limit {} mm, max range {} m",
            params.lanes, params.max_step_mm, params.max_range_m
        )?;
        writeln!(out, "lane  offset_m  range_m  lateral_m   row  reason")?;
        for (k, l) in result.lanes.iter().enumerate() {
            let d = l.dead_end;
            let row = d.row.map_or("-".to_string(), |r| r.to_string());
            writeln!(
                out,
                "{k:>4}  {:>8.3}  {:>7.3}  {:>9.3}  {row:>4}  {:?}",
                l.offset_m, d.range_m, d.lateral_m, d.reason
            )?;
        }
    }
    Ok(())
}

pub fn run(args: &MorpArgs, cfg: &Config) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut lock = stdout.lock();
    run_to(args, cfg, &mut lock)
}
