//! Criterion benchmarks of the global planner: distance fields (EDT, FMM orders 1 and 2) on a
//! seeded 1000 x 1000 grid and on the Willow Garage map, and a corner-to-corner A* query on
//! Willow on top of the distance field. The Willow cases are skipped with a message when
//! `../shared/data/maps` is absent.

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, Criterion};
use dpoom::app::bench_planning::{corner_query, random_grid};
use dpoom::app::maps::load_map;
use dpoom::nav::astar::Workspace;
use dpoom::nav::distance::{signed_distance_fmm, DistanceField, DistanceMethod, FmmOrder};
use dpoom::nav::grid::CellState;
use dpoom::nav::planner::{PlannerParams, PlanningMap};

/// The Willow Garage map under `$DPOOM_SHARED_DATA` (for worktrees that are not next to
/// `shared/`), else `../shared/data` beside the repository.
fn willow() -> Option<PathBuf> {
    let data = std::env::var_os("DPOOM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let p = data.join("maps/willow/willow-full-0.05.yaml");
    p.exists().then_some(p)
}

fn distance(c: &mut Criterion) {
    let grid = random_grid(1000, 1);
    let occ = |s: CellState| s == CellState::Occupied;
    let phi: Vec<f64> = grid.cells().iter().map(|s| if occ(*s) { -1.0 } else { 1.0 }).collect();
    let mut g = c.benchmark_group("distance_1000x1000");
    g.sample_size(10);
    g.bench_function("edt_field", |b| {
        b.iter(|| black_box(DistanceField::from_grid(&grid, DistanceMethod::Edt, occ)))
    });
    g.bench_function("fmm1_field", |b| {
        b.iter(|| black_box(DistanceField::from_grid(&grid, DistanceMethod::Fmm1, occ)))
    });
    g.bench_function("fmm1_signed", |b| {
        b.iter(|| black_box(signed_distance_fmm(&phi, 1000, 1000, FmmOrder::First)))
    });
    g.bench_function("fmm2_signed", |b| {
        b.iter(|| black_box(signed_distance_fmm(&phi, 1000, 1000, FmmOrder::Second)))
    });
    g.finish();
}

fn willow_planning(c: &mut Criterion) {
    let Some(path) = willow() else {
        eprintln!("skipping Willow benchmarks: no maps/willow under $DPOOM_SHARED_DATA or ../shared/data");
        return;
    };
    let grid = match load_map(&path) {
        Ok(m) => m.grid,
        Err(e) => {
            eprintln!("skipping Willow benchmarks: {e}");
            return;
        }
    };
    let params = PlannerParams::default();
    let mut g = c.benchmark_group("willow");
    g.sample_size(10);
    g.bench_function("planning_map_edt", |b| {
        b.iter(|| black_box(PlanningMap::new(grid.clone(), &params)))
    });
    let map = PlanningMap::new(grid.clone(), &params);
    let Some((s, e)) = corner_query(&map) else {
        eprintln!("skipping Willow A*: no corner-to-corner query");
        return;
    };
    let mut ws = Workspace::new();
    g.sample_size(30);
    g.bench_function("astar_corner_to_corner", |b| {
        b.iter(|| black_box(map.plan_cells(s, e, &mut ws, None)))
    });
    let plain = map.reweighted(&PlannerParams {
        distance_weight: 0.0,
        smooth: false,
        ..params
    });
    g.bench_function("astar_corner_to_corner_plain", |b| {
        b.iter(|| black_box(plain.plan_cells(s, e, &mut ws, None)))
    });
    g.finish();
}

criterion_group!(benches, distance, willow_planning);
criterion_main!(benches);
