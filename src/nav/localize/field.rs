//! The likelihood field of a saved map: the sensor model of Monte Carlo localization.
//!
//! [`LikelihoodField::new`] precomputes, once per map, the exact Euclidean distance from every
//! cell to the nearest occupied cell ([`edt_cells`]) and from it the per-point likelihood of the
//! likelihood-field model (Thrun, Burgard & Fox, *Probabilistic Robotics*, table 6.3, as AMCL's
//! `likelihood_field` model):
//!
//! `p(z | x) = z_hit * exp(-d² / (2 σ_hit²)) + z_rand / z_max`
//!
//! with `d` the distance from the beam's end point, placed by the particle's pose, to the
//! nearest obstacle (clamped at `max_distance_m`, and taken as `max_distance_m` outside the
//! map). The table stores `ln p` so a particle's weight is a sum of lookups.
//!
//! It also provides what the rest of localization needs from the map: the free cells with room
//! for the robot (where global localization spreads its particles), a [`MatchGrid`] of the
//! same field for the scan-matching refinement (value `exp(-d² / (2 σ_match²))`: 1 on a wall,
//! smooth around it, so the bicubic refinement has a gradient to follow), and the inlier test
//! used to detect a lost robot.
//!
//! Departure from AMCL: AMCL's `z_hit` term is unnormalised like here, but it sums cubes of
//! per-beam likelihoods (`p += pz³`), an ad-hoc score; this module's weights are the log of the
//! product of per-point likelihoods, tempered by the caller (see `mcl`).

use std::sync::Arc;

use crate::nav::distance::edt_cells;
use crate::nav::geom::Point2;
use crate::nav::grid::{CellState, MapLimits, OccupancyGrid};
use crate::nav::slam::MatchGrid;

use super::{LocalizeError, LocalizeParams};

/// Sensor-model constants of a field (a subset of [`LocalizeParams`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldModel {
    pub sigma_hit_m: f64,
    pub z_hit: f64,
    pub z_rand: f64,
    pub max_range_m: f64,
    pub max_distance_m: f64,
    pub sigma_match_m: f64,
    pub min_clearance_m: f64,
}

impl FieldModel {
    pub fn from_params(p: &LocalizeParams, max_range_m: f64) -> Self {
        Self {
            sigma_hit_m: p.sigma_hit_m,
            z_hit: p.z_hit,
            z_rand: p.z_rand,
            max_range_m,
            max_distance_m: p.max_field_distance_m,
            sigma_match_m: p.sigma_match_m,
            min_clearance_m: p.min_clearance_m,
        }
    }

    /// `ln p(z | x)` of a point `d_m` from the nearest obstacle.
    pub fn log_likelihood(&self, d_m: f64) -> f64 {
        let d = d_m.min(self.max_distance_m);
        (self.z_hit * (-d * d / (2.0 * self.sigma_hit_m * self.sigma_hit_m)).exp() + self.z_rand / self.max_range_m)
            .ln()
    }
}

/// A map's precomputed likelihood field. Cheap to share (`Arc`) between the localizer, the
/// mode switcher and benchmarks.
#[derive(Debug, Clone)]
pub struct LikelihoodField {
    grid: OccupancyGrid,
    model: FieldModel,
    /// Distance to the nearest occupied cell centre, meters, clamped at `max_distance_m`.
    dist_m: Vec<f32>,
    /// `ln p` per cell.
    log_p: Vec<f32>,
    /// `ln p` of a point outside the map.
    log_p_outside: f32,
    /// Centres of free cells at least `min_clearance_m` from any occupied cell.
    free_cells: Vec<Point2<f64>>,
    matching: Arc<MatchGrid>,
}

impl LikelihoodField {
    /// Builds the field of `grid`; `origin` names where the map came from in errors.
    pub fn new(grid: &OccupancyGrid, model: FieldModel, origin: &str) -> Result<Self, LocalizeError> {
        let lim = *grid.limits();
        if lim.is_empty() {
            return Err(LocalizeError::EmptyMap {
                origin: origin.to_string(),
                width: lim.width,
                height: lim.height,
            });
        }
        if !(lim.origin_x_m.is_finite() && lim.origin_y_m.is_finite()) {
            return Err(LocalizeError::BadOrigin {
                origin: origin.to_string(),
                x_m: lim.origin_x_m,
                y_m: lim.origin_y_m,
            });
        }
        let sources: Vec<bool> = grid.cells().iter().map(|s| *s == CellState::Occupied).collect();
        let occupied = sources.iter().filter(|s| **s).count();
        if occupied == 0 {
            return Err(LocalizeError::NoObstacles {
                origin: origin.to_string(),
            });
        }
        let cells = edt_cells(&sources, lim.width, lim.height);
        let res = lim.resolution_m;
        let dist_m: Vec<f32> = cells
            .iter()
            .map(|d| (d * res).min(model.max_distance_m) as f32)
            .collect();
        let log_p: Vec<f32> = dist_m.iter().map(|d| model.log_likelihood(*d as f64) as f32).collect();
        let free_cells: Vec<Point2<f64>> = grid
            .cells()
            .iter()
            .enumerate()
            .filter(|(i, s)| **s == CellState::Free && dist_m[*i] as f64 >= model.min_clearance_m)
            .map(|(i, _)| lim.center_of(lim.cell_at_index(i)))
            .collect();
        if free_cells.is_empty() {
            return Err(LocalizeError::NoFreeSpace {
                origin: origin.to_string(),
                clearance_m: model.min_clearance_m,
            });
        }
        let s2 = 2.0 * model.sigma_match_m * model.sigma_match_m;
        let prob: Vec<f32> = dist_m
            .iter()
            .map(|d| (-(*d as f64).powi(2) / s2).exp() as f32)
            .collect();
        let matching = MatchGrid::from_probabilities(lim, prob, 0.0)
            .map(Arc::new)
            .ok_or_else(|| LocalizeError::EmptyMap {
                origin: origin.to_string(),
                width: lim.width,
                height: lim.height,
            })?;
        Ok(Self {
            grid: grid.clone(),
            log_p_outside: model.log_likelihood(model.max_distance_m) as f32,
            model,
            dist_m,
            log_p,
            free_cells,
            matching,
        })
    }

    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    pub fn limits(&self) -> &MapLimits {
        self.grid.limits()
    }

    pub fn model(&self) -> &FieldModel {
        &self.model
    }

    /// Free cells with room for the robot (global localization's support).
    pub fn free_cells(&self) -> &[Point2<f64>] {
        &self.free_cells
    }

    /// The scan matcher's view of the field.
    pub fn match_grid(&self) -> &Arc<MatchGrid> {
        &self.matching
    }

    #[inline]
    fn index_of(&self, x_m: f64, y_m: f64) -> Option<usize> {
        let lim = self.grid.limits();
        let fx = (x_m - lim.origin_x_m) / lim.resolution_m;
        let fy = (y_m - lim.origin_y_m) / lim.resolution_m;
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (c, r) = (fx as usize, fy as usize);
        (c < lim.width && r < lim.height).then(|| r * lim.width + c)
    }

    /// `ln p(z | x)` of an end point at world position (`x_m`, `y_m`).
    #[inline]
    pub fn log_likelihood_at(&self, x_m: f64, y_m: f64) -> f32 {
        match self.index_of(x_m, y_m) {
            Some(i) => self.log_p[i],
            None => self.log_p_outside,
        }
    }

    /// Distance to the nearest obstacle of the cell containing the point, meters (clamped at
    /// `max_distance_m`; `max_distance_m` outside the map).
    #[inline]
    pub fn distance_at(&self, x_m: f64, y_m: f64) -> f64 {
        match self.index_of(x_m, y_m) {
            Some(i) => self.dist_m[i] as f64,
            None => self.model.max_distance_m,
        }
    }

    /// Whether a pose could hold the robot: inside the map, on a known-free cell, clear of
    /// walls by `min_clearance_m`.
    pub fn is_free(&self, x_m: f64, y_m: f64) -> bool {
        self.index_of(x_m, y_m).is_some_and(|i| {
            self.grid.cells()[i] == CellState::Free && self.dist_m[i] as f64 >= self.model.min_clearance_m
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::grid::Cell;

    fn model() -> FieldModel {
        FieldModel {
            sigma_hit_m: 0.1,
            z_hit: 0.9,
            z_rand: 0.1,
            max_range_m: 4.0,
            max_distance_m: 0.5,
            sigma_match_m: 0.05,
            min_clearance_m: 0.0,
        }
    }

    #[test]
    fn field_values_match_the_model_by_hand() {
        // 5 x 5 cells of 0.1 m, one occupied cell at (2, 2), the rest free.
        let lim = MapLimits::new(5, 5, 0.1, 0.0, 0.0);
        let mut g = OccupancyGrid::new(lim, CellState::Free);
        g.set(Cell::new(2, 2), CellState::Occupied);
        let f = LikelihoodField::new(&g, model(), "test").unwrap();
        let ln = |d: f64| (0.9 * (-d * d / (2.0 * 0.01)).exp() + 0.1 / 4.0).ln();
        // on the obstacle: ln(0.9 + 0.025)
        assert!((f.log_likelihood_at(0.25, 0.25) as f64 - 0.925f64.ln()).abs() < 1e-6);
        // one cell away: d = 0.1
        assert!((f.log_likelihood_at(0.35, 0.25) as f64 - ln(0.1)).abs() < 1e-6);
        // the corner cell (0, 0): d = sqrt(0.2² + 0.2²)
        let d = (0.08f64).sqrt();
        assert!((f.distance_at(0.05, 0.05) - d).abs() < 1e-6);
        assert!((f.log_likelihood_at(0.05, 0.05) as f64 - ln(d)).abs() < 1e-6);
        // outside the map: clamped at max_distance_m
        assert!((f.log_likelihood_at(-3.0, 0.0) as f64 - ln(0.5)).abs() < 1e-6);
        // the matcher's view: 1 on the wall, exp(-d²/2σ²) beside it
        let m = f.match_grid();
        assert!((m.at(2, 2) - 1.0).abs() < 1e-6);
        assert!((m.at(3, 2) as f64 - (-0.01f64 / (2.0 * 0.0025)).exp()).abs() < 1e-6);
        // 24 free cells, none excluded at zero clearance
        assert_eq!(f.free_cells().len(), 24);
    }

    #[test]
    fn clearance_excludes_cells_near_walls() {
        let lim = MapLimits::new(5, 5, 0.1, 0.0, 0.0);
        let mut g = OccupancyGrid::new(lim, CellState::Free);
        g.set(Cell::new(2, 2), CellState::Occupied);
        let f = LikelihoodField::new(
            &g,
            FieldModel {
                min_clearance_m: 0.15,
                ..model()
            },
            "test",
        )
        .unwrap();
        // the 8 neighbours (0.1 and 0.141 m away) are too close
        assert_eq!(f.free_cells().len(), 16);
        assert!(!f.is_free(0.35, 0.25));
        assert!(f.is_free(0.05, 0.05));
        assert!(!f.is_free(-1.0, 0.05));
    }

    #[test]
    fn bad_maps_give_typed_errors_naming_the_map() {
        let empty = OccupancyGrid::new(MapLimits::new(0, 0, 0.05, 0.0, 0.0), CellState::Free);
        let e = LikelihoodField::new(&empty, model(), "empty.yaml").unwrap_err();
        assert!(matches!(e, LocalizeError::EmptyMap { .. }), "{e}");
        assert!(e.to_string().contains("empty.yaml"), "{e}");
        let no_walls = OccupancyGrid::new(MapLimits::new(4, 4, 0.05, 0.0, 0.0), CellState::Free);
        let e = LikelihoodField::new(&no_walls, model(), "open.yaml").unwrap_err();
        assert!(matches!(e, LocalizeError::NoObstacles { .. }), "{e}");
        let all_walls = OccupancyGrid::new(MapLimits::new(4, 4, 0.05, 0.0, 0.0), CellState::Occupied);
        let e = LikelihoodField::new(&all_walls, model(), "solid.yaml").unwrap_err();
        assert!(matches!(e, LocalizeError::NoFreeSpace { .. }), "{e}");
        let nan = OccupancyGrid::new(MapLimits::new(4, 4, 0.05, f64::NAN, 0.0), CellState::Free);
        let e = LikelihoodField::new(&nan, model(), "nan.yaml").unwrap_err();
        assert!(matches!(e, LocalizeError::BadOrigin { .. }), "{e}");
    }
}
