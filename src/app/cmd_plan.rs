//! `dpoom plan`: one global-planning query on a map file, printed as text or JSON, optionally
//! drawn as a PNG with the plain A* path beside the modified one (like the paper's Fig. 7).
//!
//! Entry points: [`PlanArgs`] (clap) and [`run`]; [`execute`] does the work and returns a
//! [`PlanReport`] without printing, for tests and other callers.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use serde::Serialize;

use crate::app::maps::{load_map, LoadedMap};
use crate::nav::astar::Workspace;
use crate::nav::distance::DistanceMethod;
use crate::nav::geom::Point2;
use crate::nav::grid::{Cell, CellState};
use crate::nav::planner::{Plan, PlannerParams, PlanningMap};

/// Distance-field methods as CLI values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    Edt,
    Fmm1,
    Fmm2,
}

impl From<MethodArg> for DistanceMethod {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Edt => DistanceMethod::Edt,
            MethodArg::Fmm1 => DistanceMethod::Fmm1,
            MethodArg::Fmm2 => DistanceMethod::Fmm2,
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {
    /// Map file: a map_server YAML (.yaml/.yml) or a MovingAI grid (.map).
    #[arg(long)]
    pub map: PathBuf,
    /// Start as X,Y: world meters, or with --cells the file's column,row.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_xy)]
    pub start: (f64, f64),
    /// Goal as X,Y: world meters, or with --cells the file's column,row.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_xy)]
    pub goal: (f64, f64),
    /// Read --start/--goal as cell indices in the file's own layout (column, row with row 0 the
    /// top image row; a MovingAI map's x,y) and report lengths in cells.
    #[arg(long)]
    pub cells: bool,
    /// Weight of the clearance cost (0 = plain shortest path).
    #[arg(long)]
    pub distance_weight: Option<f64>,
    /// Distance-field method (default: the configured one, EDT).
    #[arg(long, value_enum)]
    pub distance_method: Option<MethodArg>,
    /// Inflation radius in meters (default: the robot's circumscribed radius).
    #[arg(long)]
    pub inflation_m: Option<f64>,
    /// Do not smooth the grid path.
    #[arg(long)]
    pub no_smooth: bool,
    /// Print a JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Draw the map, the distance field and both paths into this PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

fn parse_xy(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("{s:?} is not X,Y"))?;
    let x: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("{a:?} in {s:?} is not a number"))?;
    let y: f64 = b
        .trim()
        .parse()
        .map_err(|_| format!("{b:?} in {s:?} is not a number"))?;
    if !x.is_finite() || !y.is_finite() {
        return Err(format!("{s:?} is not finite"));
    }
    Ok((x, y))
}

/// The result of a query, as printed with `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct PlanReport {
    pub found: bool,
    /// `"m"` or `"cells"`.
    pub units: &'static str,
    /// Path length (meters, or cells with `--cells`).
    pub length: f64,
    /// A* cost of the grid path, same units.
    pub cost: f64,
    pub expansions: usize,
    pub plan_ms: f64,
    pub distance_ms: f64,
    /// Smallest clearance along the path, meters.
    pub min_clearance_m: f64,
    /// Waypoints: world meters, or file column,row with `--cells`.
    pub path: Vec<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

fn params_from(args: &PlanArgs, cfg: &crate::config::Config) -> anyhow::Result<PlannerParams> {
    let mut p = PlannerParams {
        inflation_radius_m: cfg.robot.circumscribed_radius_m(),
        ..PlannerParams::default()
    };
    if let Some(w) = args.distance_weight {
        p.distance_weight = w;
    }
    if let Some(m) = args.distance_method {
        p.distance_method = m.into();
    }
    if let Some(r) = args.inflation_m {
        p.inflation_radius_m = r;
    }
    if args.no_smooth {
        p.smooth = false;
    }
    p.validate().context("invalid planner option")?;
    Ok(p)
}

fn to_cell(map: &LoadedMap, xy: (f64, f64), cells: bool, what: &str) -> anyhow::Result<Cell> {
    if cells {
        let ok = |v: f64| v >= 0.0 && v.fract() == 0.0;
        if !ok(xy.0) || !ok(xy.1) {
            bail!("{what} {},{} is not a pair of cell indices", xy.0, xy.1);
        }
        map.cell_from_file(xy.0 as usize, xy.1 as usize).ok_or_else(|| {
            anyhow!(
                "{what} cell {},{} is outside the {} x {} map",
                xy.0,
                xy.1,
                map.grid.width(),
                map.grid.height()
            )
        })
    } else {
        map.grid.limits().cell_of(Point2::new(xy.0, xy.1)).ok_or_else(|| {
            anyhow!(
                "{what} ({}, {}) m is outside the map ({:.2} x {:.2} m from ({}, {}))",
                xy.0,
                xy.1,
                map.grid.limits().width_m(),
                map.grid.limits().height_m(),
                map.grid.limits().origin_x_m,
                map.grid.limits().origin_y_m
            )
        })
    }
}

/// Runs the query. `Ok` with `found == false` when planning failed (the report carries the
/// error); `Err` for bad arguments or an unreadable map.
pub fn execute(args: &PlanArgs, cfg: &crate::config::Config) -> anyhow::Result<(PlanReport, Option<Plan>)> {
    // One query never pays back a landmark table (a few floods of the map); `bench planning
    // plan` times the planner with one.
    let params = PlannerParams {
        landmarks: 0,
        ..params_from(args, cfg)?
    };
    let map = load_map(&args.map)?;
    let start = to_cell(&map, args.start, args.cells, "start")?;
    let goal = to_cell(&map, args.goal, args.cells, "goal")?;
    let t0 = Instant::now();
    let planning = PlanningMap::new(map.grid.clone(), &params);
    let distance_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut ws = Workspace::new();
    let t1 = Instant::now();
    let result = planning.plan_cells(start, goal, &mut ws, None);
    let plan_ms = t1.elapsed().as_secs_f64() * 1e3;
    let res = map.grid.resolution_m();
    let scale = if args.cells { 1.0 / res } else { 1.0 };
    let report = match &result {
        Ok(p) => PlanReport {
            found: true,
            units: if args.cells { "cells" } else { "m" },
            length: p.length_m * scale,
            cost: p.cost_m * scale,
            expansions: p.expansions,
            plan_ms,
            distance_ms,
            min_clearance_m: p.min_clearance_m,
            path: p
                .waypoints
                .iter()
                .map(|w| {
                    if args.cells {
                        let c = map.grid.limits().cell_of(*w).unwrap_or(Cell::new(0, 0));
                        let (x, y) = map.file_of_cell(c);
                        [x as f64, y as f64]
                    } else {
                        [w.x, w.y]
                    }
                })
                .collect(),
            error: None,
        },
        Err(e) => PlanReport {
            found: false,
            units: if args.cells { "cells" } else { "m" },
            length: 0.0,
            cost: 0.0,
            expansions: match e {
                crate::nav::planner::PlanError::NoPath { expansions }
                | crate::nav::planner::PlanError::Cancelled { expansions } => *expansions,
                _ => 0,
            },
            plan_ms,
            distance_ms,
            min_clearance_m: 0.0,
            path: vec![],
            error: Some(e.to_string()),
        },
    };
    if let Some(png) = &args.png {
        let plain = planning.reweighted(&PlannerParams {
            distance_weight: 0.0,
            smooth: false,
            ..params.clone()
        });
        let plain_plan = plain.plan_cells(start, goal, &mut ws, None).ok();
        let bytes = render_png(&planning, plain_plan.as_ref(), result.as_ref().ok(), start, goal)?;
        std::fs::write(png, bytes).with_context(|| format!("cannot write {}", png.display()))?;
    }
    Ok((report, result.ok()))
}

/// Prints the result; exits with an error when no path was found.
pub fn run(args: &PlanArgs, cfg: &crate::config::Config) -> anyhow::Result<()> {
    let (report, _) = execute(args, cfg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else if report.found {
        println!(
            "path found: {:.3} {u} ({} waypoints), cost {:.3} {u}, min clearance {:.3} m, {} expansions, A* {:.2} ms, distance field {:.2} ms",
            report.length,
            report.path.len(),
            report.cost,
            report.min_clearance_m,
            report.expansions,
            report.plan_ms,
            report.distance_ms,
            u = report.units
        );
    }
    match report.error {
        Some(e) => Err(anyhow!("{}: {e}", args.map.display())),
        None => Ok(()),
    }
}

/// Two panels side by side: plain A* (left) and the modified A* (right), each over the map
/// shaded by the distance field (darker = closer to obstacles, capped at 2 m).
pub fn render_png(
    map: &PlanningMap,
    plain: Option<&Plan>,
    modified: Option<&Plan>,
    start: Cell,
    goal: Cell,
) -> anyhow::Result<Vec<u8>> {
    let grid = map.grid();
    let (w, h) = (grid.width(), grid.height());
    let scale = (600 / w.max(h)).clamp(1, 16);
    let gap = 8usize;
    let (pw, ph) = (w * scale, h * scale);
    let mut img = Canvas::new(2 * pw + gap, ph, [255, 255, 255]);
    let field = map.field().values_m();
    for (panel, plan, colour) in [(0usize, plain, [30u8, 90, 230]), (1, modified, [220, 30, 30])] {
        let x0 = panel * (pw + gap);
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                let px = match grid.cells()[i] {
                    CellState::Occupied => [0, 0, 0],
                    CellState::Unknown => [150, 150, 150],
                    CellState::Free => {
                        let t = (field[i] / 2.0).clamp(0.0, 1.0);
                        let v = (120.0 + 135.0 * t) as u8;
                        [v, v, (160.0 + 95.0 * t) as u8]
                    }
                };
                for dy in 0..scale {
                    for dx in 0..scale {
                        img.put(x0 + col * scale + dx, (h - 1 - row) * scale + dy, px);
                    }
                }
            }
        }
        let to_px = |p: Point2<f64>| -> (f64, f64) {
            let l = grid.limits();
            let fx = (p.x - l.origin_x_m) / l.resolution_m * scale as f64;
            let fy = (p.y - l.origin_y_m) / l.resolution_m * scale as f64;
            (x0 as f64 + fx, ph as f64 - fy)
        };
        if let Some(plan) = plan {
            for seg in plan.waypoints.windows(2) {
                let (a, b) = (to_px(seg[0]), to_px(seg[1]));
                let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
                for k in 0..=n {
                    let t = k as f64 / n as f64;
                    let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                    dot(&mut img, x, y, 1, colour, x0, pw);
                }
            }
        }
        for (c, col) in [(start, [0u8, 170, 0]), (goal, [230, 140, 0])] {
            let (x, y) = to_px(grid.limits().center_of(c));
            dot(&mut img, x, y, 3i64.max(scale as i64 / 2), col, x0, pw);
        }
    }
    crate::nav::raster::encode_png(img.width, img.height, 3, &img.rgb).context("cannot encode PNG")
}

/// An RGB picture being drawn, top row first.
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        Self {
            width,
            height,
            rgb: fill.repeat(width * height),
        }
    }

    fn put(&mut self, x: usize, y: usize, colour: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y * self.width + x);
            self.rgb[i..i + 3].copy_from_slice(&colour);
        }
    }
}

fn dot(img: &mut Canvas, x: f64, y: f64, r: i64, colour: [u8; 3], x0: usize, pw: usize) {
    let (cx, cy) = (x.floor() as i64, y.floor() as i64);
    for dy in -r..=r {
        for dx in -r..=r {
            let (px, py) = (cx + dx, cy + dy);
            if px >= x0 as i64 && px < (x0 + pw) as i64 && py >= 0 {
                img.put(px as usize, py as usize, colour);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xy_parsing() {
        assert_eq!(parse_xy("1.5,-2"), Ok((1.5, -2.0)));
        assert_eq!(parse_xy(" 3 , 4 "), Ok((3.0, 4.0)));
        assert!(parse_xy("3").is_err());
        assert!(parse_xy("a,1").is_err());
        assert!(parse_xy("inf,1").is_err());
    }
}
