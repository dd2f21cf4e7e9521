//! Map-to-map registration: the rigid transform between two maps of the same place.
//!
//! Maps of one building made on different dates (the Fetch office of the shared data) each
//! have their own frame. To grade localization in one against a simulated world built from the
//! other, the simulator needs `reference_from_moving`. [`register_grids`] finds it by treating
//! the moving map's occupied cells as one big scan, centred on their centroid: a global
//! branch-and-bound search ([`match_branch_and_bound`], full turn, window the size of the
//! reference map) on a wide likelihood field, then least-squares refinement ([`refine`]) on
//! progressively narrower fields. Walls that moved between the dates are outliers the fields'
//! saturation tolerates.

use crate::nav::geom::{Point2, Pose2};
use crate::nav::grid::{CellState, OccupancyGrid};
use crate::nav::slam::matcher::{match_branch_and_bound, refine, score_nearest, PrecomputedGrids};
use crate::nav::slam::MatcherParams;

use super::field::{FieldModel, LikelihoodField};
use super::LocalizeError;

/// The registration and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    pub reference_from_moving: Pose2,
    /// Mean field value (0..1, `exp(-d²/2σ²)` with σ = 5 cm) of the moving map's walls.
    pub score: f64,
    /// Share of the moving map's wall points within 0.1 m of a reference wall.
    pub inlier_fraction: f64,
}

/// One point per `spacing_m` square of the occupied cells of `grid`.
fn wall_points(grid: &OccupancyGrid, spacing_m: f64) -> Vec<Point2<f64>> {
    let lim = *grid.limits();
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for (i, s) in grid.cells().iter().enumerate() {
        if *s != CellState::Occupied {
            continue;
        }
        let p = lim.center_of(lim.cell_at_index(i));
        if seen.insert(((p.x / spacing_m).floor() as i64, (p.y / spacing_m).floor() as i64)) {
            out.push(p);
        }
    }
    out
}

fn field(grid: &OccupancyGrid, sigma_m: f64, origin: &str) -> Result<LikelihoodField, LocalizeError> {
    LikelihoodField::new(
        grid,
        FieldModel {
            sigma_hit_m: sigma_m,
            z_hit: 0.9,
            z_rand: 0.1,
            max_range_m: 10.0,
            max_distance_m: 4.0 * sigma_m,
            sigma_match_m: sigma_m,
            min_clearance_m: 0.0,
        },
        origin,
    )
}

/// `reference_from_moving` for two maps of the same place. `None` when no alignment puts at
/// least `min_score` of the moving map's walls near the reference's at the coarse level.
pub fn register_grids(
    reference: &OccupancyGrid,
    moving: &OccupancyGrid,
    min_score: f64,
) -> Result<Option<Registration>, LocalizeError> {
    let coarse = field(reference, 0.25, "reference map")?;
    let pts = wall_points(moving, 0.4);
    if pts.len() < 10 {
        return Err(LocalizeError::NoObstacles {
            origin: "moving map".into(),
        });
    }
    let c = pts.iter().fold(nalgebra::Vector2::zeros(), |a, p| a + p.coords) / pts.len() as f64;
    let local: Vec<Point2<f64>> = pts.iter().map(|p| Point2::from(p.coords - c)).collect();
    let lim = *reference.limits();
    let center = Pose2::new(
        lim.origin_x_m + lim.width_m() / 2.0,
        lim.origin_y_m + lim.height_m() / 2.0,
        0.0,
    );
    let window = lim.width_m().max(lim.height_m()) / 2.0;
    let pre = PrecomputedGrids::new(coarse.match_grid(), 8);
    // The angular lattice: one cell at 6 m from the centroid; the wide field and the
    // refinement below absorb the error further out.
    let Some(found) = match_branch_and_bound(&pre, &local, &center, window, std::f64::consts::PI, 6.0, min_score)
    else {
        return Ok(None);
    };
    let fine_pts: Vec<Point2<f64>> = wall_points(moving, 0.1)
        .into_iter()
        .map(|p| Point2::from(p.coords - c))
        .collect();
    let free = MatcherParams {
        translation_weight: 0.0,
        rotation_weight: 0.0,
        refine_iterations: 60,
        ..MatcherParams::default()
    };
    let mut pose = found.pose;
    for sigma in [0.25, 0.12, 0.05] {
        let f = field(reference, sigma, "reference map")?;
        pose = refine(f.match_grid(), &fine_pts, &pose, &pose, &free);
    }
    let fine = field(reference, 0.05, "reference map")?;
    let score = score_nearest(fine.match_grid(), &fine_pts, &pose);
    let inliers = fine_pts
        .iter()
        .filter(|p| {
            let q = pose.transform_point(**p);
            fine.distance_at(q.x, q.y) <= 0.1
        })
        .count() as f64
        / fine_pts.len() as f64;
    // pose maps centred moving points into the reference: reference_from_moving = pose ∘ T(-c).
    let reference_from_moving = pose.compose(&Pose2::new(-c.x, -c.y, 0.0));
    Ok(Some(Registration {
        reference_from_moving,
        score,
        inlier_fraction: inliers,
    }))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::nav::geom::wrap_angle;
    use crate::nav::grid::{Cell, MapLimits};

    /// An L-shaped room with a pillar, drawn into a grid with `world_from_grid` applied to the
    /// drawing (so two grids of the same room in different frames can be made).
    pub(crate) fn room(world_from_drawing: &Pose2, lim: MapLimits) -> OccupancyGrid {
        let mut g = OccupancyGrid::new(lim, CellState::Free);
        let segs = [
            ((0.0, 0.0), (8.0, 0.0)),
            ((8.0, 0.0), (8.0, 4.0)),
            ((8.0, 4.0), (4.0, 4.0)),
            ((4.0, 4.0), (4.0, 7.0)),
            ((4.0, 7.0), (0.0, 7.0)),
            ((0.0, 7.0), (0.0, 0.0)),
            ((1.5, 1.5), (2.3, 1.5)),
            ((2.3, 1.5), (2.3, 2.0)),
            ((6.0, 1.0), (6.0, 2.5)),
        ];
        for ((x0, y0), (x1, y1)) in segs {
            let (x0, y0, x1, y1): (f64, f64, f64, f64) = (x0, y0, x1, y1);
            let n = (x1 - x0).hypot(y1 - y0) / 0.01;
            for k in 0..=n as usize {
                let t = k as f64 / n;
                let p = world_from_drawing.transform_point(Point2::new(x0 + t * (x1 - x0), y0 + t * (y1 - y0)));
                if let Some(c) = lim.cell_of(p) {
                    g.set(c, CellState::Occupied);
                }
            }
        }
        g
    }

    #[test]
    fn registration_recovers_a_known_transform() {
        let a_from_drawing = Pose2::new(1.0, 1.0, 0.0);
        let b_from_drawing = Pose2::new(3.0, 0.5, 0.7);
        let a = room(&a_from_drawing, MapLimits::new(220, 200, 0.05, 0.0, 0.0));
        let mut b = room(&b_from_drawing, MapLimits::new(240, 240, 0.05, -2.0, 0.0));
        // the B map has changed: a box that A does not have
        for r in 40..50 {
            for c in 90..100 {
                b.set(Cell::new(c, r), CellState::Occupied);
            }
        }
        let reg = register_grids(&a, &b, 0.3).unwrap().expect("registered");
        let truth = a_from_drawing.compose(&b_from_drawing.inverse());
        let got = reg.reference_from_moving;
        // compare where both put a few points of B
        for p in [Point2::new(0.0, 1.0), Point2::new(6.0, 5.0), Point2::new(3.0, 3.0)] {
            let e = (got.transform_point(p) - truth.transform_point(p)).norm();
            assert!(e < 0.05, "point {p:?} off by {e} m ({got:?} vs {truth:?})");
        }
        assert!(wrap_angle(got.yaw_rad - truth.yaw_rad).abs() < 0.01);
        assert!(reg.inlier_fraction > 0.8, "{reg:?}");
    }
}
