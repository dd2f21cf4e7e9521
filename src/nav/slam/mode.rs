//! One interface for mapping and localization, switchable live: [`SlamEngine`].
//!
//! The console feeds one engine the same sensor streams whatever it is doing
//! ([`push_wheels`](SlamEngine::push_wheels), [`push_imu`](SlamEngine::push_imu),
//! [`push_depth_frame`](SlamEngine::push_depth_frame)) and reads [`pose`](SlamEngine::pose),
//! [`mode`](SlamEngine::mode) and [`occupancy_grid`](SlamEngine::occupancy_grid). The operator
//! switches with:
//!
//! - [`switch_to_localization`](SlamEngine::switch_to_localization): the mapping system's
//!   occupancy grid (laid over the map it was extending, if any) becomes the localization map;
//!   the localizer starts at the current pose with a tight covariance, so it is tracking at
//!   once. The mapping session (pose graph and keyframes) is kept for the way back.
//! - [`switch_to_mapping`](SlamEngine::switch_to_mapping): mapping resumes at the localizer's
//!   pose. With a kept session, [`SlamSystem::resume`] continues that graph (new keyframes are
//!   chained to the last saved one). A map that came from a file has no session: mapping starts
//!   a new graph in the map's frame at the current pose, and the file's map stays underneath as
//!   the base that the new observations extend ([`occupancy_grid`](SlamEngine::occupancy_grid)
//!   lays the new grid over it). Known limitation: the new scans are matched against the new
//!   submaps only, not against the base map.
//!
//! A switch is all-or-nothing: when the new component cannot be built (an empty map, say), the
//! engine keeps running in its old mode and the error says why.

use std::borrow::Cow;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::export::{SavedKeyframe, SavedSession};
use super::odometry::WheelGeometry;
use super::pose_graph::PoseGraph;
use super::scan::Scan;
use super::system::{SlamParams, SlamSystem};
use crate::hw::{DepthFrame, ImuSample, WheelTicks};
use crate::nav::geom::Pose2;
use crate::nav::grid::{CellState, MapLimits, OccupancyGrid};
use crate::nav::localize::{
    LikelihoodField, LocalizationState, LocalizeError, LocalizeParams, Localizer, PoseEstimate,
};

/// What the engine is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlamMode {
    Mapping,
    Localization,
}

/// The pose after one frame, and how sure the engine is of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineOutcome {
    pub map_from_base: Pose2,
    pub mode: SlamMode,
    /// Localization's state; `None` while mapping.
    pub localization: Option<LocalizationState>,
}

enum Inner {
    Mapping {
        slam: Box<SlamSystem>,
    },
    Localizing {
        localizer: Box<Localizer>,
        /// The mapping session the map came from, to resume.
        session: Option<SavedSession>,
    },
}

/// Mapping or localization behind one interface. See the module doc.
pub struct SlamEngine {
    slam_params: SlamParams,
    localize_params: LocalizeParams,
    wheels: WheelGeometry,
    seed: u64,
    /// The map loaded from a file, if the engine started from one: no session can rebuild it,
    /// so it stays under whatever mapping adds (see [`overlay`]).
    base: Option<OccupancyGrid>,
    pose: Pose2,
    inner: Inner,
}

impl std::fmt::Debug for SlamEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SlamEngine")
            .field("mode", &self.mode())
            .field("pose", &self.pose)
            .field("has_base_map", &self.base.is_some())
            .finish()
    }
}

impl SlamEngine {
    /// Mapping from scratch (the map frame is the odometry frame at start).
    pub fn mapping(
        slam_params: SlamParams,
        localize_params: LocalizeParams,
        wheels: WheelGeometry,
        seed: u64,
    ) -> Result<Self, LocalizeError> {
        localize_params.validate()?;
        let slam = SlamSystem::new(slam_params.clone(), wheels)?;
        Ok(Self::mapping_with(
            slam,
            Pose2::IDENTITY,
            slam_params,
            localize_params,
            wheels,
            seed,
        ))
    }

    /// Mapping from scratch with the map frame placed so the robot starts at `map_from_base`
    /// (a known start pose: the simulator's, or an operator's), instead of at the origin.
    pub fn mapping_from(
        map_from_base: Pose2,
        slam_params: SlamParams,
        localize_params: LocalizeParams,
        wheels: WheelGeometry,
        seed: u64,
    ) -> Result<Self, LocalizeError> {
        localize_params.validate()?;
        let slam = SlamSystem::resume(
            slam_params.clone(),
            wheels,
            start_session(map_from_base),
            Some(map_from_base),
        )?;
        Ok(Self::mapping_with(
            slam,
            map_from_base,
            slam_params,
            localize_params,
            wheels,
            seed,
        ))
    }

    fn mapping_with(
        slam: SlamSystem,
        pose: Pose2,
        slam_params: SlamParams,
        localize_params: LocalizeParams,
        wheels: WheelGeometry,
        seed: u64,
    ) -> Self {
        Self {
            slam_params,
            localize_params,
            wheels,
            seed,
            base: None,
            pose,
            inner: Inner::Mapping { slam: Box::new(slam) },
        }
    }

    /// Localization in a saved map (`origin` names it in errors). `initial` is the operator's
    /// `(map_from_base, sigma_xy_m, sigma_yaw_rad)`; `None` starts global localization.
    pub fn localizing(
        map: &OccupancyGrid,
        origin: &str,
        initial: Option<(Pose2, f64, f64)>,
        slam_params: SlamParams,
        localize_params: LocalizeParams,
        wheels: WheelGeometry,
        seed: u64,
    ) -> Result<Self, LocalizeError> {
        slam_params.validate()?;
        let mut localizer = build_localizer(map, origin, &slam_params, &localize_params, wheels, seed)?;
        if let Some((pose, sxy, syaw)) = initial {
            localizer.set_pose(pose, sxy, syaw)?;
        }
        Ok(Self {
            pose: localizer.pose(),
            slam_params,
            localize_params,
            wheels,
            seed,
            base: Some(map.clone()),
            inner: Inner::Localizing {
                localizer: Box::new(localizer),
                session: None,
            },
        })
    }

    pub fn mode(&self) -> SlamMode {
        match self.inner {
            Inner::Mapping { .. } => SlamMode::Mapping,
            Inner::Localizing { .. } => SlamMode::Localization,
        }
    }

    /// The latest `map_from_base`.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Localization's estimate (covariance, state); `None` while mapping.
    pub fn localization(&self) -> Option<&PoseEstimate> {
        match &self.inner {
            Inner::Localizing { localizer, .. } => Some(localizer.estimate()),
            Inner::Mapping { .. } => None,
        }
    }

    /// The mapping system, while mapping (loop-closure jobs, trajectory, sessions).
    pub fn slam(&mut self) -> Option<&mut SlamSystem> {
        match &mut self.inner {
            Inner::Mapping { slam } => Some(slam.as_mut()),
            Inner::Localizing { .. } => None,
        }
    }

    /// The localizer, while localizing (set an operator's pose, start global localization).
    pub fn localizer(&mut self) -> Option<&mut Localizer> {
        match &mut self.inner {
            Inner::Localizing { localizer, .. } => Some(localizer.as_mut()),
            Inner::Mapping { .. } => None,
        }
    }

    pub fn push_wheels(&mut self, ticks: &WheelTicks) -> Result<(), LocalizeError> {
        match &mut self.inner {
            Inner::Mapping { slam } => {
                slam.push_wheels(ticks)?;
            }
            Inner::Localizing { localizer, .. } => {
                localizer.push_wheels(ticks)?;
            }
        }
        Ok(())
    }

    pub fn push_imu(&mut self, sample: &ImuSample) {
        match &mut self.inner {
            Inner::Mapping { slam } => slam.push_imu(sample),
            Inner::Localizing { localizer, .. } => localizer.push_imu(sample),
        }
    }

    /// Takes `pose` as the engine's pose and reports it with the mode.
    fn outcome(&mut self, pose: Pose2, localization: Option<LocalizationState>) -> EngineOutcome {
        self.pose = pose;
        EngineOutcome {
            map_from_base: pose,
            mode: self.mode(),
            localization,
        }
    }

    pub fn push_depth_frame(&mut self, frame: &DepthFrame) -> Result<EngineOutcome, LocalizeError> {
        let (pose, localization) = match &mut self.inner {
            Inner::Mapping { slam } => (slam.push_depth_frame(frame)?.map_from_base, None),
            Inner::Localizing { localizer, .. } => {
                let o = localizer.push_depth_frame(frame);
                (o.estimate.pose, Some(o.estimate.state))
            }
        };
        Ok(self.outcome(pose, localization))
    }

    /// One scan in `base_link` with the caller's `odom_from_base` (a laser with its own
    /// odometry; tests). The engine's own wheel odometry is not used for it.
    pub fn push_scan(
        &mut self,
        stamp_s: f64,
        odom_from_base: Pose2,
        scan: Scan,
    ) -> Result<EngineOutcome, LocalizeError> {
        let (pose, localization) = match &mut self.inner {
            Inner::Mapping { slam } => (slam.push_scan(stamp_s, odom_from_base, scan)?.map_from_base, None),
            Inner::Localizing { localizer, .. } => {
                let o = localizer.push_scan(stamp_s, odom_from_base, &scan);
                (o.estimate.pose, Some(o.estimate.state))
            }
        };
        Ok(self.outcome(pose, localization))
    }

    /// The map: while mapping, the mapping system's grid over the base map (if any); while
    /// localizing, the localization map.
    pub fn occupancy_grid(&mut self) -> Cow<'_, OccupancyGrid> {
        match &mut self.inner {
            Inner::Localizing { localizer, .. } => Cow::Owned(localizer.field().grid().clone()),
            Inner::Mapping { slam } => {
                let grid = slam.occupancy_grid();
                match &self.base {
                    Some(base) => Cow::Owned(overlay(base, grid)),
                    None => Cow::Borrowed(grid),
                }
            }
        }
    }

    /// Mapping -> localization on the current map, keeping the pose. No-op when localizing.
    pub fn switch_to_localization(&mut self) -> Result<(), LocalizeError> {
        let Inner::Mapping { slam } = &mut self.inner else {
            return Ok(());
        };
        let grid = match &self.base {
            Some(base) => overlay(base, slam.occupancy_grid()),
            None => slam.occupancy_grid().clone(),
        };
        let session = slam.save_session();
        let mut localizer = build_localizer(
            &grid,
            "the mapping session's map",
            &self.slam_params,
            &self.localize_params,
            self.wheels,
            self.seed,
        )?;
        // The mapping estimate is good to a few centimetres: start tracking at once. The gyro
        // bias the pose graph learned carries over (the localizer cannot estimate it).
        localizer.set_pose(self.pose, 0.03, 0.02)?;
        localizer.set_gyro_bias_radps(slam.gyro_bias_radps());
        self.inner = Inner::Localizing {
            localizer: Box::new(localizer),
            session: Some(session),
        };
        Ok(())
    }

    /// Localization -> mapping at the current pose, extending the map. No-op when mapping.
    pub fn switch_to_mapping(&mut self) -> Result<(), LocalizeError> {
        let Inner::Localizing { session, localizer } = &mut self.inner else {
            return Ok(());
        };
        let bias_radps = localizer.gyro_bias_radps();
        let pose = self.pose;
        let session = match session {
            Some(s) if !s.keyframes.is_empty() => s.clone(),
            _ => start_session(pose),
        };
        // On failure the engine keeps localizing, the kept session untouched for a later try.
        let mut slam = SlamSystem::resume(self.slam_params.clone(), self.wheels, session, Some(pose))?;
        slam.set_gyro_bias_radps(bias_radps);
        self.inner = Inner::Mapping { slam: Box::new(slam) };
        Ok(())
    }
}

fn build_localizer(
    map: &OccupancyGrid,
    origin: &str,
    slam_params: &SlamParams,
    params: &LocalizeParams,
    wheels: WheelGeometry,
    seed: u64,
) -> Result<Localizer, LocalizeError> {
    let model = Localizer::field_model(params);
    let field = LikelihoodField::new(map, model, origin)?;
    Localizer::new(
        Arc::new(field),
        params.clone(),
        slam_params.scan.clone(),
        slam_params.odometry.clone(),
        wheels,
        seed,
    )
}

/// A one-keyframe session at `map_from_base` with nothing seen yet: resuming it starts a new
/// graph in the map's frame.
fn start_session(map_from_base: Pose2) -> SavedSession {
    let mut graph = PoseGraph::new();
    graph.add_node(map_from_base);
    SavedSession {
        version: SavedSession::VERSION,
        graph,
        keyframes: vec![SavedKeyframe {
            stamp_s: 0.0,
            scan: Scan::default(),
            cloud: Vec::new(),
        }],
    }
}

/// `top`'s known cells over `base`, on `base`'s resolution, covering both.
pub fn overlay(base: &OccupancyGrid, top: &OccupancyGrid) -> OccupancyGrid {
    let bl = *base.limits();
    let tl = *top.limits();
    if tl.is_empty() {
        return base.clone();
    }
    let res = bl.resolution_m;
    let x0 = bl.origin_x_m.min(tl.origin_x_m);
    let y0 = bl.origin_y_m.min(tl.origin_y_m);
    let x1 = (bl.origin_x_m + bl.width_m()).max(tl.origin_x_m + tl.width_m());
    let y1 = (bl.origin_y_m + bl.height_m()).max(tl.origin_y_m + tl.height_m());
    // Whole base cells, so the base's cells keep their place.
    let c0 = ((x0 - bl.origin_x_m) / res).floor();
    let r0 = ((y0 - bl.origin_y_m) / res).floor();
    let c1 = ((x1 - bl.origin_x_m) / res).ceil();
    let r1 = ((y1 - bl.origin_y_m) / res).ceil();
    let lim = MapLimits::new(
        (c1 - c0) as usize,
        (r1 - r0) as usize,
        res,
        bl.origin_x_m + c0 * res,
        bl.origin_y_m + r0 * res,
    );
    let mut out = OccupancyGrid::new(lim, CellState::Unknown);
    for i in 0..lim.len() {
        let c = lim.cell_at_index(i);
        let p = lim.center_of(c);
        let s = match top.state_at(p) {
            Some(s @ (CellState::Free | CellState::Occupied)) => s,
            _ => base.state_at(p).unwrap_or(CellState::Unknown),
        };
        if s != CellState::Unknown {
            out.set(c, s);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RobotConfig;
    use crate::nav::grid::Cell;
    use crate::nav::localize::mcl::tests::{cast, room_map, route};

    fn wheels() -> WheelGeometry {
        WheelGeometry::from_robot(&RobotConfig::default())
    }

    fn loc_params() -> LocalizeParams {
        LocalizeParams {
            max_particles: 3000,
            ..LocalizeParams::default()
        }
    }

    #[test]
    fn overlay_puts_known_top_cells_over_the_base_and_covers_both() {
        let mut base = OccupancyGrid::new(MapLimits::new(4, 4, 0.5, 0.0, 0.0), CellState::Free);
        base.set(Cell::new(0, 0), CellState::Occupied);
        let mut top = OccupancyGrid::new(MapLimits::new(4, 2, 0.5, 1.0, 1.0), CellState::Unknown);
        top.set(Cell::new(0, 0), CellState::Occupied); // world (1.25, 1.25) = base cell (2, 2)
        top.set(Cell::new(3, 1), CellState::Free); // world (2.75, 1.75): outside the base
        let g = overlay(&base, &top);
        assert_eq!(g.limits().origin_x_m, 0.0);
        assert_eq!(g.width(), 6);
        assert_eq!(g.height(), 4);
        assert_eq!(g.get(Cell::new(0, 0)), Some(CellState::Occupied));
        assert_eq!(g.get(Cell::new(2, 2)), Some(CellState::Occupied));
        assert_eq!(g.get(Cell::new(1, 1)), Some(CellState::Free)); // top unknown: base shows
        assert_eq!(g.get(Cell::new(5, 3)), Some(CellState::Free));
        assert_eq!(g.get(Cell::new(5, 0)), Some(CellState::Unknown));
    }

    /// Feeds laser-like scans through the mapping system (push_scan) along the route.
    fn map_room(engine: &mut SlamEngine, truth: &[Pose2]) {
        let grid = room_map();
        let start = truth[0];
        for (k, t) in truth.iter().enumerate() {
            let odom = start.between(t);
            let scan = cast(&grid, t, 180, std::f64::consts::TAU - 0.05, 6.0);
            engine.push_scan(k as f64 * 0.1, odom, scan).unwrap();
        }
    }

    #[test]
    fn mapping_from_a_known_start_builds_the_map_in_the_world_frame() {
        let truth = route();
        let start = truth[0];
        let mut e = SlamEngine::mapping_from(start, SlamParams::default(), loc_params(), wheels(), 3).unwrap();
        assert_eq!(e.pose(), start);
        let grid = room_map();
        for (k, t) in truth[..120].iter().enumerate() {
            // Odometry starts at its own origin; the engine places it at `start`.
            let odom = start.between(t);
            let scan = cast(&grid, t, 180, std::f64::consts::TAU - 0.05, 6.0);
            let o = e.push_scan(k as f64 * 0.1, odom, scan).unwrap();
            assert!(o.map_from_base.distance_to(t) < 0.1, "scan {k}: {o:?} vs {t:?}");
        }
        // The walls land where the room's walls are (world frame, not the start's).
        let built = e.occupancy_grid().into_owned();
        let (mut hits, mut total) = (0, 0);
        for row in 0..built.height() {
            for col in 0..built.width() {
                let c = Cell::new(col, row);
                if built.get(c) != Some(CellState::Occupied) {
                    continue;
                }
                total += 1;
                let w = built.limits().center_of(c);
                let near = (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let p = nalgebra::Point2::new(w.x + dx as f64 * 0.05, w.y + dy as f64 * 0.05);
                        grid.state_at(p) == Some(CellState::Occupied)
                    })
                });
                hits += usize::from(near);
            }
        }
        assert!(
            total > 50 && hits * 10 >= total * 9,
            "{hits} of {total} occupied cells on the room's walls"
        );
    }

    #[test]
    fn mapping_to_localization_and_back_keeps_the_pose() {
        let truth = route();
        let mut e = SlamEngine::mapping(SlamParams::default(), loc_params(), wheels(), 3).unwrap();
        // an empty mapping session cannot become a localization map: a typed error, still mapping
        let err = e.switch_to_localization().unwrap_err();
        assert!(
            matches!(err, LocalizeError::NoObstacles { .. } | LocalizeError::EmptyMap { .. }),
            "{err}"
        );
        assert_eq!(e.mode(), SlamMode::Mapping);
        map_room(&mut e, &truth[..200]);
        let pose = e.pose();
        let keyframes = e.slam().unwrap().keyframe_count();
        assert!(keyframes > 5);
        // the gyro bias mapping learned goes to the localizer and comes back
        let Inner::Mapping { slam } = &mut e.inner else {
            panic!("mapping")
        };
        slam.set_gyro_bias_radps(0.0021);
        e.switch_to_localization().unwrap();
        let Inner::Localizing { localizer, .. } = &e.inner else {
            panic!("localizing")
        };
        assert_eq!(localizer.gyro_bias_radps(), 0.0021);
        assert_eq!(e.mode(), SlamMode::Localization);
        assert_eq!(e.pose(), pose);
        assert_eq!(e.localization().unwrap().state, LocalizationState::Tracking);
        assert!(e.occupancy_grid().count(CellState::Occupied) > 100);
        // localize on a few more scans (in the SLAM frame: map = truth[0]⁻¹ ∘ world)
        let start = truth[0];
        let grid = room_map();
        for (k, t) in truth[200..230].iter().enumerate() {
            let odom = start.between(t);
            let scan = cast(&grid, t, 90, 85f64.to_radians(), 4.0);
            let o = e.push_scan(20.0 + k as f64 * 0.1, odom, scan).unwrap();
            let want = start.between(t);
            assert_eq!(o.localization, Some(LocalizationState::Tracking), "scan {k}");
            assert!(o.map_from_base.distance_to(&want) < 0.1, "scan {k}: {o:?} vs {want:?}");
        }
        let pose = e.pose();
        e.switch_to_mapping().unwrap();
        assert_eq!(e.mode(), SlamMode::Mapping);
        assert_eq!(e.pose(), pose);
        assert_eq!(e.slam().unwrap().keyframe_count(), keyframes, "the session was resumed");
        assert_eq!(e.slam().unwrap().gyro_bias_radps(), 0.0021);
        // the first scan after resuming is placed at the kept pose, whatever the new odometry
        let t = truth[229];
        let scan = cast(&grid, &t, 180, std::f64::consts::TAU - 0.05, 6.0);
        let o = e.push_scan(30.0, Pose2::new(3.0, 1.0, 0.5), scan).unwrap();
        assert!(o.map_from_base.distance_to(&start.between(&t)) < 0.1, "{o:?}");
        assert!(o.map_from_base.distance_to(&pose) < 0.05, "{o:?} vs {pose:?}");
    }

    #[test]
    fn localization_in_a_file_map_switches_to_mapping_that_extends_it() {
        let grid = room_map();
        let truth = route();
        let mut e = SlamEngine::localizing(
            &grid,
            "room.yaml",
            Some((truth[0], 0.05, 0.03)),
            SlamParams::default(),
            loc_params(),
            wheels(),
            1,
        )
        .unwrap();
        assert_eq!(e.mode(), SlamMode::Localization);
        assert_eq!(e.pose(), truth[0]);
        e.switch_to_mapping().unwrap();
        assert_eq!(e.mode(), SlamMode::Mapping);
        assert_eq!(e.pose(), truth[0]);
        // mapping starts in the file map's frame at the kept pose
        let t = truth[0];
        let scan = cast(&grid, &t, 180, std::f64::consts::TAU - 0.05, 6.0);
        let o = e.push_scan(1.0, Pose2::new(5.0, -3.0, 1.0), scan).unwrap();
        assert!(o.map_from_base.distance_to(&t) < 1e-9, "{o:?}");
        // the map shown is the file's map with the new observations over it
        let before = grid.count(CellState::Occupied);
        let shown = e.occupancy_grid().into_owned();
        assert!(shown.count(CellState::Occupied) >= before * 9 / 10);
        // and back: localizing in the extended map at the same pose
        let before_switch = e.pose();
        assert!(before_switch.distance_to(&t) < 1e-9);
        e.switch_to_localization().unwrap();
        assert_eq!(e.pose(), before_switch);
        assert_eq!(e.mode(), SlamMode::Localization);
        // bad map input is a typed error
        let empty = OccupancyGrid::new(MapLimits::new(0, 0, 0.05, 0.0, 0.0), CellState::Unknown);
        let err = SlamEngine::localizing(
            &empty,
            "nothing.yaml",
            None,
            SlamParams::default(),
            loc_params(),
            wheels(),
            1,
        )
        .unwrap_err();
        assert!(err.to_string().contains("nothing.yaml"), "{err}");
    }
}
