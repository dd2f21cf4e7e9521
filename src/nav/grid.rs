//! Occupancy grids: one type owns resolution, origin and all world/cell conversion.
//!
//! Storage follows ROS `nav_msgs/OccupancyGrid`: row-major, row 0 at the origin (lowest y),
//! column index growing with x. Out-of-bounds queries answer `None`. The origin is the world
//! position of the corner of cell (0, 0); map yaw is not supported (map_server origins with a
//! non-zero yaw are rejected by the loaders).

use serde::{Deserialize, Serialize};

use super::geom::Point2;

/// A cell index: `col` grows with x, `row` grows with y.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cell {
    pub col: usize,
    pub row: usize,
}

impl Cell {
    pub fn new(col: usize, row: usize) -> Self {
        Self { col, row }
    }
}

/// The geometry of a grid: size, resolution and origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapLimits {
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    /// World position of the outer corner of cell (0, 0).
    pub origin_x_m: f64,
    pub origin_y_m: f64,
}

impl MapLimits {
    pub fn new(width: usize, height: usize, resolution_m: f64, origin_x_m: f64, origin_y_m: f64) -> Self {
        assert!(
            resolution_m > 0.0 && resolution_m.is_finite(),
            "resolution must be positive"
        );
        Self {
            width,
            height,
            resolution_m,
            origin_x_m,
            origin_y_m,
        }
    }

    pub fn len(&self) -> usize {
        self.width * self.height
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cell containing a world point, or `None` outside the grid.
    #[inline]
    pub fn cell_of(&self, p: Point2<f64>) -> Option<Cell> {
        let fx = (p.x - self.origin_x_m) / self.resolution_m;
        let fy = (p.y - self.origin_y_m) / self.resolution_m;
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (col, row) = (fx as usize, fy as usize);
        (col < self.width && row < self.height).then_some(Cell { col, row })
    }

    /// The world position of a cell's centre.
    #[inline]
    pub fn center_of(&self, c: Cell) -> Point2<f64> {
        Point2::new(
            self.origin_x_m + (c.col as f64 + 0.5) * self.resolution_m,
            self.origin_y_m + (c.row as f64 + 0.5) * self.resolution_m,
        )
    }

    #[inline]
    pub fn index(&self, c: Cell) -> Option<usize> {
        (c.col < self.width && c.row < self.height).then(|| c.row * self.width + c.col)
    }

    #[inline]
    pub fn cell_at_index(&self, i: usize) -> Cell {
        Cell {
            col: i % self.width,
            row: i / self.width,
        }
    }

    /// A signed neighbour, or `None` when it leaves the grid.
    #[inline]
    pub fn offset(&self, c: Cell, dcol: isize, drow: isize) -> Option<Cell> {
        let col = c.col as isize + dcol;
        let row = c.row as isize + drow;
        (col >= 0 && row >= 0 && (col as usize) < self.width && (row as usize) < self.height).then_some(Cell {
            col: col as usize,
            row: row as usize,
        })
    }

    pub fn width_m(&self) -> f64 {
        self.width as f64 * self.resolution_m
    }
    pub fn height_m(&self) -> f64 {
        self.height as f64 * self.resolution_m
    }
}

/// What is known of a cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum CellState {
    Free = 0,
    Occupied = 1,
    Unknown = 2,
}

/// A trinary occupancy grid.
#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    limits: MapLimits,
    cells: Vec<CellState>,
    /// See [`OccupancyGrid::revision`].
    revision: u64,
}

/// Source of grid revisions, unique across the process.
static NEXT_REVISION: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

fn fresh_revision() -> u64 {
    NEXT_REVISION.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// Equal limits and cells (the revision is bookkeeping, not content).
impl PartialEq for OccupancyGrid {
    fn eq(&self, other: &Self) -> bool {
        self.limits == other.limits && self.cells == other.cells
    }
}

impl OccupancyGrid {
    pub fn new(limits: MapLimits, fill: CellState) -> Self {
        Self {
            cells: vec![fill; limits.len()],
            limits,
            revision: fresh_revision(),
        }
    }

    /// Builds a grid from cells in storage order (row 0 = lowest y). Returns `None` when the
    /// length does not match the limits.
    pub fn from_cells(limits: MapLimits, cells: Vec<CellState>) -> Option<Self> {
        (cells.len() == limits.len()).then(|| Self {
            limits,
            cells,
            revision: fresh_revision(),
        })
    }

    /// A number that identifies this content: a clone keeps it, every change gets a new one
    /// (unique in the process), so a cache keyed by it (the renderer's merged wall rectangles)
    /// is invalidated exactly when the grid changes, without hashing its cells.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    pub fn limits(&self) -> &MapLimits {
        &self.limits
    }
    pub fn width(&self) -> usize {
        self.limits.width
    }
    pub fn height(&self) -> usize {
        self.limits.height
    }
    pub fn resolution_m(&self) -> f64 {
        self.limits.resolution_m
    }
    pub fn cells(&self) -> &[CellState] {
        &self.cells
    }

    #[inline]
    pub fn get(&self, c: Cell) -> Option<CellState> {
        self.limits.index(c).map(|i| self.cells[i])
    }

    #[inline]
    pub fn set(&mut self, c: Cell, state: CellState) -> bool {
        match self.limits.index(c) {
            Some(i) => {
                if self.cells[i] != state {
                    self.cells[i] = state;
                    self.revision = fresh_revision();
                }
                true
            }
            None => false,
        }
    }

    /// The state at a world point, `None` outside the grid.
    pub fn state_at(&self, p: Point2<f64>) -> Option<CellState> {
        self.limits.cell_of(p).and_then(|c| self.get(c))
    }

    pub fn is_occupied(&self, c: Cell) -> bool {
        self.get(c) == Some(CellState::Occupied)
    }

    pub fn count(&self, state: CellState) -> usize {
        self.cells.iter().filter(|s| **s == state).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_cell_round_trip_and_bounds() {
        let lim = MapLimits::new(20, 10, 0.05, -1.0, 2.0);
        let c = Cell::new(7, 3);
        let p = lim.center_of(c);
        assert_eq!(lim.cell_of(p), Some(c));
        assert_eq!(lim.cell_of(Point2::new(-1.01, 2.1)), None);
        assert_eq!(lim.cell_of(Point2::new(-1.0 + 20.0 * 0.05 + 1e-9, 2.1)), None);
        assert_eq!(lim.cell_of(Point2::new(f64::NAN, 2.1)), None);
        assert_eq!(lim.offset(Cell::new(0, 0), -1, 0), None);
        assert_eq!(lim.offset(Cell::new(0, 0), 1, 1), Some(Cell::new(1, 1)));
    }

    #[test]
    fn set_and_get() {
        let mut g = OccupancyGrid::new(MapLimits::new(4, 4, 1.0, 0.0, 0.0), CellState::Free);
        assert!(g.set(Cell::new(1, 2), CellState::Occupied));
        assert!(!g.set(Cell::new(9, 2), CellState::Occupied));
        assert!(g.is_occupied(Cell::new(1, 2)));
        assert_eq!(g.count(CellState::Occupied), 1);
        assert_eq!(g.state_at(Point2::new(1.5, 2.5)), Some(CellState::Occupied));
    }
}
