//! `dpoom bench distance` and `dpoom bench plan`: timing of the distance fields (against
//! scikit-fmm in the same run) and of the global planner on a real building map.
//!
//! Entry points: [`BenchArgs`] and [`run`]. `distance` builds a seeded random
//! `size x size` grid, times our EDT and both FMM orders (median of `--repeats`), writes the
//! level-set function to a temporary `.npy`, runs `scripts/bench_fmm.py` (scikit-fmm) on it,
//! and prints both medians, the speed ratio and the largest difference between the two FMM
//! results. When Python or scikit-fmm is missing it says so and prints our numbers alone.
//! `plan` times the distance field and a corner-to-corner A* query on the Willow Garage map.
//! [`random_grid`] and [`corner_query`] are shared with `benches/planning.rs`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::app::maps::load_map;
use crate::nav::astar::Workspace;
use crate::nav::distance::{signed_distance_fmm, DistanceField, DistanceMethod, FmmOrder};
use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};
use crate::nav::planner::{PlannerParams, PlanningMap, UnknownPolicy};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchWhat {
    /// Distance fields: ours vs scikit-fmm on a random grid.
    Distance,
    /// The global planner on a building map.
    Plan,
}

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    #[arg(value_enum)]
    pub what: BenchWhat,
    /// Grid side for `distance`, cells.
    #[arg(long, default_value_t = 1000)]
    pub size: usize,
    /// Timed repetitions; the median is reported.
    #[arg(long, default_value_t = 7)]
    pub repeats: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Map for `plan`.
    #[arg(long, default_value = "../shared/data/maps/willow/willow-full-0.05.yaml")]
    pub map: PathBuf,
    /// Python interpreter for the scikit-fmm comparison.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// The scikit-fmm script.
    #[arg(long, default_value = "scripts/bench_fmm.py")]
    pub script: PathBuf,
    #[arg(long)]
    pub json: bool,
}

/// A seeded random indoor-like grid: a border wall plus rectangles and discs, about 15 %
/// occupied, 5 cm cells.
pub fn random_grid(size: usize, seed: u64) -> OccupancyGrid {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut g = OccupancyGrid::new(MapLimits::new(size, size, 0.05, 0.0, 0.0), CellState::Free);
    for i in 0..size {
        for c in [
            Cell::new(i, 0),
            Cell::new(i, size - 1),
            Cell::new(0, i),
            Cell::new(size - 1, i),
        ] {
            g.set(c, CellState::Occupied);
        }
    }
    let n = (size * size / 4000).max(4);
    let max_side = (size / 25).max(2);
    for k in 0..n {
        let (cx, cy) = (rng.random_range(0..size), rng.random_range(0..size));
        if k % 2 == 0 {
            let (w, h) = (rng.random_range(1..=max_side), rng.random_range(1..=max_side));
            for y in cy..(cy + h).min(size) {
                for x in cx..(cx + w).min(size) {
                    g.set(Cell::new(x, y), CellState::Occupied);
                }
            }
        } else {
            let r = rng.random_range(1..=max_side / 2 + 1) as isize;
            for dy in -r..=r {
                for dx in -r..=r {
                    if dx * dx + dy * dy <= r * r {
                        let (x, y) = (cx as isize + dx, cy as isize + dy);
                        if x >= 0 && y >= 0 {
                            g.set(Cell::new(x as usize, y as usize), CellState::Occupied);
                        }
                    }
                }
            }
        }
    }
    g
}

/// A start near the lower-left corner and a goal near the upper-right one, both safe and
/// connected (tries the nearest candidates in turn). `None` when no pair is found.
pub fn corner_query(map: &PlanningMap) -> Option<(Cell, Cell)> {
    let (w, h) = (map.grid().width(), map.grid().height());
    let mut safe: Vec<Cell> = (0..w * h)
        .map(|i| Cell::new(i % w, i / w))
        .filter(|c| map.is_safe(*c))
        .collect();
    if safe.len() < 2 {
        return None;
    }
    safe.sort_by_key(|c| c.col + c.row);
    let mut ws = Workspace::new();
    let lows: Vec<Cell> = safe.iter().take(5).copied().collect();
    let highs: Vec<Cell> = safe.iter().rev().take(5).copied().collect();
    for s in &lows {
        for g in &highs {
            if map.plan_cells(*s, *g, &mut ws, None).is_ok() {
                return Some((*s, *g));
            }
        }
    }
    None
}

/// Medians of repeated runs: wall-clock time, and the time the thread actually ran on a CPU
/// (`None` where the OS does not say). On a loaded machine the wall time includes waiting
/// for a core; the on-CPU time does not, so it is the steadier number to compare versions
/// by (it still includes cache and memory contention).
#[derive(Debug, Clone, Copy, Serialize)]
struct Timing {
    wall_ms: f64,
    cpu_ms: Option<f64>,
}

/// The calling thread's CPU time, seconds.
fn thread_cpu_s() -> Option<f64> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec for the duration of the call.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_ms(repeats: usize, mut f: impl FnMut()) -> Timing {
    let mut wall = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..repeats.max(1) {
        let c0 = thread_cpu_s();
        let t0 = Instant::now();
        f();
        wall.push(t0.elapsed().as_secs_f64() * 1e3);
        if let (Some(a), Some(b)) = (c0, thread_cpu_s()) {
            cpu.push((b - a) * 1e3);
        }
    }
    let cpu_ms = (cpu.len() == wall.len()).then(|| median(cpu));
    Timing {
        wall_ms: median(wall),
        cpu_ms,
    }
}

fn median_ms(repeats: usize, f: impl FnMut()) -> f64 {
    time_ms(repeats, f).wall_ms
}

/// " (on-CPU x ms)" when known.
fn cpu_note(t: Timing) -> String {
    t.cpu_ms.map(|c| format!(" (on-CPU {c:.2} ms)")).unwrap_or_default()
}

/// Encodes a row-major f64 array as a NumPy `.npy` (version 1.0, little-endian).
pub fn encode_npy(values: &[f64], rows: usize, cols: usize) -> Vec<u8> {
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Pad so that magic (6) + version (2) + length (2) + header is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.reserve(values.len() * 8);
    for v in values {
        out.extend(v.to_le_bytes());
    }
    out
}

/// Decodes a `.npy` written by NumPy with dtype `<f8`, C order; returns (values, shape).
pub fn decode_npy(bytes: &[u8]) -> anyhow::Result<(Vec<f64>, Vec<usize>)> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("not a .npy file");
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!("unsupported .npy version {v}"),
    };
    let header = std::str::from_utf8(bytes.get(start..start + hlen).context("truncated .npy header")?)?;
    if !header.contains("'<f8'") || header.contains("'fortran_order': True") {
        bail!("expected little-endian float64 in C order, header {header:?}");
    }
    let shape_txt = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split('(').nth(1))
        .and_then(|s| s.split(')').next())
        .context("no shape in .npy header")?;
    let shape: Vec<usize> = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    let n: usize = shape.iter().product();
    let data = &bytes[start + hlen..];
    if data.len() != n * 8 {
        bail!(".npy data has {} bytes, shape {shape:?} needs {}", data.len(), n * 8);
    }
    Ok((
        data.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect(),
        shape,
    ))
}

#[derive(Debug, Serialize)]
struct SkfmmTimes {
    order1_ms: f64,
    order2_ms: f64,
    version: String,
    /// Largest |ours − scikit-fmm| over the grid, cells.
    max_diff_order1: f64,
    max_diff_order2: f64,
}

#[derive(Debug, Serialize)]
struct DistanceReport {
    size: usize,
    repeats: usize,
    occupied_fraction: f64,
    edt_field_ms: f64,
    fmm1_ms: f64,
    fmm2_ms: f64,
    /// On-CPU medians (see `Timing`); the ratios use the wall times, as scikit-fmm's do.
    fmm1_cpu_ms: Option<f64>,
    fmm2_cpu_ms: Option<f64>,
    fmm1_field_ms: f64,
    skfmm: Option<SkfmmTimes>,
    skfmm_missing: Option<String>,
    ratio_order1: Option<f64>,
    ratio_order2: Option<f64>,
}

#[derive(Debug, Serialize)]
struct PlanBenchReport {
    map: String,
    width: usize,
    height: usize,
    start: [usize; 2],
    goal: [usize; 2],
    repeats: usize,
    /// Distance field, cost factors and move masks: what a map refresh costs (no landmarks,
    /// as while mapping).
    distance_field_ms: f64,
    /// The same plus the landmark table: preparing a saved map for the default planner.
    with_landmarks_ms: f64,
    landmarks: usize,
    /// The distance field alone (the planner's configured method).
    field_only_ms: f64,
    astar_ms: f64,
    astar_cpu_ms: Option<f64>,
    /// Wall time per expansion: with `expansions`, it says whether a change made the search
    /// do less or do it faster.
    ns_per_expansion: f64,
    /// Length of the smoothed path, meters.
    length_m: f64,
    /// A* cost of the grid path, meters: with the length, it shows the path is unchanged.
    cost_m: f64,
    expansions: usize,
    /// The same query with plain octile A* (no landmarks), same run.
    astar_plain_ms: f64,
    astar_plain_cpu_ms: Option<f64>,
    expansions_plain: usize,
    /// Plain over landmark A* wall time.
    speedup: f64,
}

fn run_skfmm(args: &BenchArgs, phi: &[f64], n: usize, ours: (&[f64], &[f64])) -> Result<SkfmmTimes, String> {
    let dir = TempDir::new().map_err(|e| format!("cannot create a temp dir: {e}"))?;
    let input = dir.0.join("phi.npy");
    std::fs::write(&input, encode_npy(phi, n, n)).map_err(|e| format!("cannot write {}: {e}", input.display()))?;
    let prefix = dir.0.join("skfmm");
    let out = Command::new(&args.python)
        .arg(&args.script)
        .arg("--input")
        .arg(&input)
        .arg("--repeats")
        .arg(args.repeats.to_string())
        .arg("--out-prefix")
        .arg(&prefix)
        .output()
        .map_err(|e| format!("cannot run {}: {e} (is Python installed?)", args.python))?;
    if !out.status.success() {
        return Err(format!(
            "{} {} failed: {}",
            args.python,
            args.script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("bad output from {}: {e}", args.script.display()))?;
    let num = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_f64())
            .ok_or_else(|| format!("{} printed no {k}", args.script.display()))
    };
    let diff = |path: PathBuf, mine: &[f64]| -> Result<f64, String> {
        let bytes = std::fs::read(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let (theirs, _) = decode_npy(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(theirs.iter().zip(mine).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max))
    };
    Ok(SkfmmTimes {
        order1_ms: num("order1_ms")?,
        order2_ms: num("order2_ms")?,
        version: v.get("version").and_then(|x| x.as_str()).unwrap_or("?").to_string(),
        max_diff_order1: diff(with_suffix(&prefix, "_o1.npy"), ours.0)?,
        max_diff_order2: diff(with_suffix(&prefix, "_o2.npy"), ours.1)?,
    })
}

/// A scratch directory removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> std::io::Result<Self> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let p = std::env::temp_dir().join(format!("dpoom-bench-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p)?;
        Ok(Self(p))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn with_suffix(p: &Path, s: &str) -> PathBuf {
    let mut o = p.as_os_str().to_owned();
    o.push(s);
    PathBuf::from(o)
}

fn bench_distance(args: &BenchArgs) -> anyhow::Result<()> {
    let n = args.size;
    if !(16..=8000).contains(&n) {
        bail!("--size {n} must be within [16, 8000]");
    }
    let grid = random_grid(n, args.seed);
    let phi: Vec<f64> = grid
        .cells()
        .iter()
        .map(|s| if *s == CellState::Occupied { -1.0 } else { 1.0 })
        .collect();
    let occ = |s: CellState| s == CellState::Occupied;
    let edt_field_ms = median_ms(args.repeats, || {
        drop(std::hint::black_box(DistanceField::from_grid(
            &grid,
            DistanceMethod::Edt,
            occ,
        )))
    });
    let fmm1_field_ms = median_ms(args.repeats, || {
        drop(std::hint::black_box(DistanceField::from_grid(
            &grid,
            DistanceMethod::Fmm1,
            occ,
        )))
    });
    let mut o1 = vec![];
    let mut o2 = vec![];
    let fmm1 = time_ms(args.repeats, || {
        o1 = signed_distance_fmm(&phi, n, n, FmmOrder::First).unwrap_or_default()
    });
    let fmm2 = time_ms(args.repeats, || {
        o2 = signed_distance_fmm(&phi, n, n, FmmOrder::Second).unwrap_or_default()
    });
    let (fmm1_ms, fmm2_ms) = (fmm1.wall_ms, fmm2.wall_ms);
    let (skfmm, skfmm_missing) = match run_skfmm(args, &phi, n, (&o1, &o2)) {
        Ok(t) => (Some(t), None),
        Err(e) => (None, Some(e)),
    };
    let report = DistanceReport {
        size: n,
        repeats: args.repeats,
        occupied_fraction: grid.count(CellState::Occupied) as f64 / (n * n) as f64,
        edt_field_ms,
        fmm1_ms,
        fmm2_ms,
        fmm1_cpu_ms: fmm1.cpu_ms,
        fmm2_cpu_ms: fmm2.cpu_ms,
        fmm1_field_ms,
        ratio_order1: skfmm.as_ref().map(|s| s.order1_ms / fmm1_ms),
        ratio_order2: skfmm.as_ref().map(|s| s.order2_ms / fmm2_ms),
        skfmm,
        skfmm_missing,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "distance fields on a seeded {n} x {n} grid ({:.1} % occupied), median of {}:",
        100.0 * report.occupied_fraction,
        args.repeats
    );
    println!("  planner field, exact EDT          {:8.2} ms", report.edt_field_ms);
    println!("  planner field, FMM order 1        {:8.2} ms", report.fmm1_field_ms);
    println!(
        "  signed distance, FMM order 1      {:8.2} ms{}",
        report.fmm1_ms,
        cpu_note(fmm1)
    );
    println!(
        "  signed distance, FMM order 2      {:8.2} ms{}",
        report.fmm2_ms,
        cpu_note(fmm2)
    );
    match (&report.skfmm, &report.skfmm_missing) {
        (Some(s), _) => {
            println!(
                "  scikit-fmm {} distance, order 1 {:8.2} ms  (ours {:.1}x faster, max diff {:.2e} cells)",
                s.version,
                s.order1_ms,
                s.order1_ms / fmm1_ms,
                s.max_diff_order1
            );
            println!(
                "  scikit-fmm {} distance, order 2 {:8.2} ms  (ours {:.1}x faster, max diff {:.2e} cells)",
                s.version,
                s.order2_ms,
                s.order2_ms / fmm2_ms,
                s.max_diff_order2
            );
        }
        (None, Some(e)) => println!("  scikit-fmm comparison skipped: {e}"),
        (None, None) => {}
    }
    Ok(())
}

fn bench_plan(args: &BenchArgs) -> anyhow::Result<()> {
    let loaded = load_map(&args.map)?;
    let params = PlannerParams::default();
    let plain_params = PlannerParams {
        landmarks: 0,
        ..params.clone()
    };
    let mut plain = None;
    let distance_field_ms = median_ms(args.repeats, || {
        plain = Some(PlanningMap::new(loaded.grid.clone(), &plain_params))
    });
    let plain = plain.context("no planning map")?;
    let mut map = None;
    // Fewer repeats: each is a few floods of the map.
    let with_landmarks_ms = median_ms(args.repeats.div_ceil(4).max(1), || {
        map = Some(PlanningMap::new(loaded.grid.clone(), &params))
    });
    let map = map.context("no planning map")?;
    let field_only_ms = median_ms(args.repeats, || {
        drop(std::hint::black_box(DistanceField::from_grid(
            &loaded.grid,
            params.distance_method,
            // The planner's obstacle rule (`PlanningMap::new`).
            |s| {
                s == CellState::Occupied || (s == CellState::Unknown && params.unknown_policy == UnknownPolicy::Blocked)
            },
        )))
    });
    let (s, g) = corner_query(&map).context("no connected corner-to-corner query on this map")?;
    let mut ws = Workspace::new();
    let mut last = None;
    let astar = time_ms(args.repeats, || last = map.plan_cells(s, g, &mut ws, None).ok());
    let plan = last.context("the corner query stopped finding a path")?;
    let mut ws_plain = Workspace::new();
    let mut last_plain = None;
    let astar_plain = time_ms(args.repeats, || {
        last_plain = plain.plan_cells(s, g, &mut ws_plain, None).ok()
    });
    let plan_plain = last_plain.context("the corner query stopped finding a path")?;
    let report = PlanBenchReport {
        map: args.map.display().to_string(),
        width: map.grid().width(),
        height: map.grid().height(),
        start: [s.col, s.row],
        goal: [g.col, g.row],
        repeats: args.repeats,
        distance_field_ms,
        with_landmarks_ms,
        landmarks: map.landmarks().map_or(0, |l| l.count()),
        field_only_ms,
        astar_ms: astar.wall_ms,
        astar_cpu_ms: astar.cpu_ms,
        ns_per_expansion: astar.wall_ms * 1e6 / plan.expansions.max(1) as f64,
        length_m: plan.length_m,
        cost_m: plan.cost_m,
        expansions: plan.expansions,
        astar_plain_ms: astar_plain.wall_ms,
        astar_plain_cpu_ms: astar_plain.cpu_ms,
        expansions_plain: plan_plain.expansions,
        speedup: astar_plain.wall_ms / astar.wall_ms.max(1e-9),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "planning on {} ({} x {}), median of {}:",
            report.map, report.width, report.height, args.repeats
        );
        println!(
            "  distance field + costs  {:8.2} ms  (the field alone {:.2} ms)",
            report.distance_field_ms, report.field_only_ms
        );
        println!(
            "  + {} landmarks            {:8.2} ms  (prepared once per saved map)",
            report.landmarks, report.with_landmarks_ms
        );
        println!(
            "  A* corner to corner     {:8.2} ms{}  ({} expansions, {:.0} ns each, {:.3} m long, cost {:.6} m, cells {:?} -> {:?})",
            report.astar_ms,
            cpu_note(astar),
            report.expansions,
            report.ns_per_expansion,
            report.length_m,
            report.cost_m,
            report.start,
            report.goal
        );
        println!(
            "  the same, plain octile  {:8.2} ms{}  ({} expansions, {:.3} m long, cost {:.6} m; landmarks {:.1}x faster)",
            report.astar_plain_ms,
            cpu_note(astar_plain),
            report.expansions_plain,
            plan_plain.length_m,
            plan_plain.cost_m,
            report.speedup
        );
    }
    Ok(())
}

pub fn run(args: &BenchArgs, _cfg: &crate::config::Config) -> anyhow::Result<()> {
    match args.what {
        BenchWhat::Distance => bench_distance(args),
        BenchWhat::Plan => bench_plan(args),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trip() {
        let v: Vec<f64> = (0..12).map(|i| i as f64 * 0.5 - 1.0).collect();
        let bytes = encode_npy(&v, 3, 4);
        assert_eq!((bytes.len() - v.len() * 8) % 64, 0);
        let (back, shape) = decode_npy(&bytes).unwrap();
        assert_eq!((back, shape), (v, vec![3, 4]));
        assert!(decode_npy(&bytes[..bytes.len() - 1]).is_err());
        assert!(decode_npy(b"hello").is_err());
    }

    #[test]
    fn random_grid_is_seeded_and_walled() {
        let a = random_grid(100, 3);
        assert_eq!(a, random_grid(100, 3));
        assert_ne!(a, random_grid(100, 4));
        assert!(a.is_occupied(Cell::new(0, 50)) && a.is_occupied(Cell::new(99, 99)));
        let f = a.count(CellState::Occupied) as f64 / 1e4;
        assert!(f > 0.04 && f < 0.5, "{f}");
    }

    #[test]
    fn corner_query_on_an_open_room() {
        let mut g = OccupancyGrid::new(MapLimits::new(40, 30, 0.05, 0.0, 0.0), CellState::Free);
        for i in 0..40 {
            g.set(Cell::new(i, 0), CellState::Occupied);
        }
        let map = PlanningMap::new(g, &PlannerParams::default());
        let (s, e) = corner_query(&map).unwrap();
        assert!(map.is_safe(s) && map.is_safe(e));
        assert!(s.col + s.row < 15 && e.col + e.row > 60, "{s:?} {e:?}");
    }
}
