//! Demonstrations: the original Gazebo CSVs and dpoom's own native CSVs, as labelled windows.
//!
//! - **Original** (`time,goal_x,goal_y,linear_x,angular_z,yaw,deadends` + 6 unnamed columns): one
//!   row per MORP frame of a human joystick run. As the original `make_history_data`: the first
//!   10 rows of each file are skipped, the label of the window ending at row t is the command of
//!   row t+1, and windows run over `t in H-1 .. len-H` (23,072 windows for H = 4 on the 18 files).
//! - **Native** (header starting `dpoom-native-demo`): one row per decision of a run in our
//!   simulator, written by [`NativeDemoWriter`]: the goal in `base_link`, the command in effect,
//!   the label (the expert's command for that state, which DAgger records even when the policy
//!   drove) and the lanes' dead-end ranges, then (files written since the `native-memory` layout)
//!   the same lanes with the obstacle memory folded in (`seen_*`) and the memory's side sectors
//!   (`sector_*`, [`crate::nav::policy::il::MemoryInput`]). The window ending at row t is
//!   labelled with row t's label. A native model reads `range_*`, a native-memory model
//!   `seen_*` and `sector_*`.
//!
//! Parsing is strict: a malformed cell is an error naming the file, line and column.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::hw::VelocityCommand;
use crate::nav::geom::{Point2, Pose2};
use crate::nav::policy::il::{InputLayout, LayoutSpec, Step};

/// Rows skipped at the start of each original file (`skip_data_front`).
pub const ORIGINAL_SKIP_ROWS: usize = 10;
/// First header cell of a native demonstration file.
pub const NATIVE_MAGIC: &str = "dpoom-native-demo";

/// One file of demonstrations, encoded for a layout.
#[derive(Debug, Clone)]
pub struct Demo {
    pub path: PathBuf,
    pub layout: InputLayout,
    pub rows: Vec<DemoRow>,
    /// How windows are labelled (see the module docs).
    pub label_next_row: bool,
}

#[derive(Debug, Clone)]
pub struct DemoRow {
    pub step: Step,
    pub label: [f32; 2],
}

/// A labelled training sample: the raw network input and the target (v, omega).
#[derive(Debug, Clone)]
pub struct Sample {
    pub x: Vec<f32>,
    pub y: [f32; 2],
    /// The window's last step: the nearest of its lanes' dead-ends and side sectors, in
    /// meters (native layouts; infinite for the original layout, whose lanes are pixels). What
    /// `--near-m` oversamples by.
    pub clearance_m: f32,
}

impl Demo {
    /// The demonstration mirrored left to right ([`Step::mirrored`], labels' turn rates
    /// negated); `None` for the original layout, whose state is in the world frame.
    pub fn mirrored(&self) -> Option<Demo> {
        if self.layout == InputLayout::OriginalGazebo {
            return None;
        }
        let rows = self
            .rows
            .iter()
            .map(|r| DemoRow {
                step: r.step.mirrored(),
                label: [r.label[0], -r.label[1]],
            })
            .collect();
        Some(Demo {
            path: self.path.clone(),
            layout: self.layout,
            rows,
            label_next_row: self.label_next_row,
        })
    }

    /// The labelled windows of this file for `spec` (which must have the file's layout).
    pub fn windows(&self, spec: &LayoutSpec) -> anyhow::Result<Vec<Sample>> {
        if spec.layout != self.layout {
            bail!(
                "{} holds {} demonstrations, the model reads the {} layout",
                self.path.display(),
                self.layout.as_str(),
                spec.layout.as_str()
            );
        }
        let h = spec.history;
        let n = self.rows.len();
        let (first, end) = if self.label_next_row {
            (h.saturating_sub(1), n.saturating_sub(h))
        } else {
            (h.saturating_sub(1), n)
        };
        let mut out = Vec::with_capacity(end.saturating_sub(first));
        let mut x = Vec::new();
        for t in first..end {
            let window: Vec<&Step> = self.rows[t + 1 - h..=t].iter().map(|r| &r.step).collect();
            spec.encode(&window, &mut x)
                .with_context(|| format!("{} row {t}", self.path.display()))?;
            let y = if self.label_next_row {
                self.rows[t + 1].label
            } else {
                self.rows[t].label
            };
            let clearance_m = match spec.layout {
                InputLayout::OriginalGazebo => f32::INFINITY,
                InputLayout::Native | InputLayout::NativeMemory => step_clearance_m(&self.rows[t].step),
            };
            out.push(Sample {
                x: x.clone(),
                y,
                clearance_m,
            });
        }
        Ok(out)
    }
}

/// The nearest of a native step's lane dead-ends and side sectors, in meters.
pub fn step_clearance_m(step: &Step) -> f32 {
    nearest_finite_m(step.dead_ends.iter().chain(&step.sectors).map(|&d| f64::from(d))) as f32
}

/// The nearest of `distances_m` that is finite (infinite when none is): a step's clearance,
/// from its lane dead-ends (or the memory's lanes) and side sectors.
pub fn nearest_finite_m(distances_m: impl IntoIterator<Item = f64>) -> f64 {
    distances_m
        .into_iter()
        .filter(|d| d.is_finite())
        .fold(f64::INFINITY, f64::min)
}

fn cell<'a>(cells: &[&'a str], i: usize, path: &Path, line: usize) -> anyhow::Result<&'a str> {
    cells
        .get(i)
        .copied()
        .with_context(|| format!("{}:{line}: missing column {}", path.display(), i + 1))
}

fn num(cells: &[&str], i: usize, path: &Path, line: usize) -> anyhow::Result<f64> {
    let c = cell(cells, i, path, line)?;
    let v: f64 = c
        .trim()
        .parse()
        .with_context(|| format!("{}:{line}: column {} is `{c}`, not a number", path.display(), i + 1))?;
    if !v.is_finite() {
        bail!(
            "{}:{line}: column {} is `{c}`, not a finite number",
            path.display(),
            i + 1
        );
    }
    Ok(v)
}

/// Parses a demonstration file's text (either format, told apart by the header).
pub fn parse_demo(text: &str, path: &Path, spec_for_native: Option<&LayoutSpec>) -> anyhow::Result<Demo> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        bail!("{} is empty", path.display());
    };
    let head: Vec<&str> = header.split(',').map(str::trim).collect();
    if head.first() == Some(&NATIVE_MAGIC) {
        let lanes = head.iter().filter(|h| h.starts_with("range_")).count();
        if lanes == 0 {
            bail!("{}: the header names no `range_*` columns", path.display());
        }
        let spec = spec_for_native.cloned().unwrap_or_else(|| LayoutSpec::native(4, lanes));
        if spec.lanes != lanes {
            bail!(
                "{} has {lanes} lanes, the model reads {} lanes",
                path.display(),
                spec.lanes
            );
        }
        let memory = spec.layout == InputLayout::NativeMemory;
        let seen_at = head.iter().position(|h| *h == "seen_0_m");
        let sector_at = head.iter().position(|h| *h == "sector_0_m");
        let sectors = head.iter().filter(|h| h.starts_with("sector_")).count();
        let (seen_at, sector_at) = match (memory, seen_at, sector_at) {
            (false, ..) => (0, 0),
            (true, Some(a), Some(b)) if sectors == spec.sectors() => (a, b),
            (true, ..) => bail!(
                "{}: a native-memory model reads `seen_*` and {} `sector_*` columns; the file has \
                 {sectors} sectors{}",
                path.display(),
                spec.sectors(),
                if seen_at.is_none() { " and no `seen_*`" } else { "" }
            ),
        };
        let mut rows = Vec::new();
        for (i, l) in lines {
            let c: Vec<&str> = l.split(',').collect();
            let line = i + 1;
            let goal = Point2::new(num(&c, 1, path, line)?, num(&c, 2, path, line)?);
            let cmd = VelocityCommand::new(num(&c, 3, path, line)?, num(&c, 4, path, line)?);
            let label = [num(&c, 5, path, line)? as f32, num(&c, 6, path, line)? as f32];
            let cols = |at: usize, n: usize| {
                (0..n)
                    .map(|k| num(&c, at + k, path, line))
                    .collect::<anyhow::Result<Vec<f64>>>()
            };
            let step = if memory {
                spec.native_memory_step(
                    cols(seen_at, lanes)?.into_iter(),
                    cols(sector_at, sectors)?.into_iter(),
                    goal,
                    cmd,
                )
            } else {
                spec.native_step_ranges(cols(7, lanes)?.into_iter(), goal, cmd)
            };
            rows.push(DemoRow { step, label });
        }
        return Ok(Demo {
            path: path.to_path_buf(),
            layout: spec.layout,
            rows,
            label_next_row: false,
        });
    }
    if head.len() < 7 || head[..6] != ["time", "goal_x", "goal_y", "linear_x", "angular_z", "yaw"] {
        bail!(
            "{}: header `{header}` is neither the original demonstrations' \
             (`time,goal_x,goal_y,linear_x,angular_z,yaw,deadends`) nor `{NATIVE_MAGIC},...`",
            path.display()
        );
    }
    let spec = LayoutSpec::original(1);
    let mut rows = Vec::new();
    // Every row is checked, the skipped ones too: a corrupt file is refused, not half-read.
    for (k, (i, l)) in lines.enumerate() {
        let c: Vec<&str> = l.split(',').collect();
        let line = i + 1;
        if c.len() != 13 {
            bail!(
                "{}:{line}: {} columns, the original demonstrations have 13",
                path.display(),
                c.len()
            );
        }
        let (gx, gy) = (num(&c, 1, path, line)?, num(&c, 2, path, line)?);
        let (v, w) = (num(&c, 3, path, line)?, num(&c, 4, path, line)?);
        let yaw = num(&c, 5, path, line)?;
        let px = (6..13)
            .map(|k| {
                let v = num(&c, k, path, line)?;
                if !(0.0..=10_000.0).contains(&v) {
                    bail!(
                        "{}:{line}: dead-end {v} in column {} is out of range",
                        path.display(),
                        k + 1
                    );
                }
                Ok(v as u32)
            })
            .collect::<anyhow::Result<Vec<u32>>>()?;
        // goal_x/goal_y are goal minus robot: a robot at the origin with the goal at (gx, gy).
        let step = spec.original_step(
            &px,
            Pose2::new(0.0, 0.0, yaw),
            Point2::new(gx, gy),
            VelocityCommand::new(v, w),
        );
        if k < ORIGINAL_SKIP_ROWS {
            continue;
        }
        rows.push(DemoRow {
            step,
            label: [v as f32, w as f32],
        });
    }
    Ok(Demo {
        path: path.to_path_buf(),
        layout: InputLayout::OriginalGazebo,
        rows,
        label_next_row: true,
    })
}

/// Teleop demonstrations from a dpoom session log (MCAP): every decision where the operator
/// drove (`commander` = teleop in `/dpoom/state`) becomes a row: the goal in `base_link` and the
/// command of that decision (the label) from the state message, the command in effect before it
/// from the previous state message, the dead-end ranges from `/dpoom/lanes` at the same stamp.
/// That is plain teleop in the console and also interactive DAgger: while MORP-IL drives, the
/// operator's corrections are the only rows recorded as labels. Decisions without a goal are
/// skipped (the state relative to the goal is undefined).
pub fn parse_mcap_demo(path: &Path, spec: &LayoutSpec) -> anyhow::Result<Demo> {
    use crate::app::recorder::schema::Topic;
    if spec.layout != InputLayout::Native {
        bail!(
            "{}: session logs hold lanes but not the obstacle memory; train a `native` model on them",
            path.display()
        );
    }
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lanes: std::collections::HashMap<u64, Vec<f64>> = std::collections::HashMap::new();
    let mut states: Vec<(u64, serde_json::Value)> = Vec::new();
    let end = crate::app::recorder::read::scan(
        std::io::BufReader::new(file),
        |m| -> anyhow::Result<()> {
            let topic = m.channel.topic.as_str();
            if topic != Topic::State.name() && topic != Topic::Lanes.name() {
                return Ok(());
            }
            let v: serde_json::Value = serde_json::from_slice(m.data).with_context(|| {
                format!(
                    "{}: a {topic} message at {} ns is not JSON",
                    path.display(),
                    m.log_time_ns
                )
            })?;
            if topic == Topic::Lanes.name() {
                let r = v["lanes"]
                    .as_array()
                    .map(|a| a.iter().map(|l| l["range_m"].as_f64().unwrap_or(0.0)).collect())
                    .unwrap_or_default();
                lanes.insert(m.log_time_ns, r);
            } else {
                states.push((m.log_time_ns, v));
            }
            Ok(())
        },
        |_| Ok(()),
    )?;
    if let Some(why) = &end.stop_reason {
        eprintln!("{}: read up to where {why}", path.display());
    }
    let cmd_of = |v: &serde_json::Value| {
        VelocityCommand::new(
            v["command"]["linear_mps"].as_f64().unwrap_or(0.0),
            v["command"]["angular_radps"].as_f64().unwrap_or(0.0),
        )
    };
    let mut rows = Vec::new();
    let mut prev = VelocityCommand::STOP;
    for (ns, v) in &states {
        let cmd = cmd_of(v);
        let in_effect = prev;
        prev = cmd;
        if v["commander"] != "teleop" {
            continue;
        }
        let (Some(gx), Some(gy)) = (v["goal_in_base"]["x_m"].as_f64(), v["goal_in_base"]["y_m"].as_f64()) else {
            continue;
        };
        let Some(r) = lanes.get(ns) else { continue };
        if r.len() != spec.lanes {
            bail!(
                "{}: lanes at {ns} ns hold {} lanes, the model reads {}",
                path.display(),
                r.len(),
                spec.lanes
            );
        }
        rows.push(DemoRow {
            step: spec.native_step_ranges(r.iter().copied(), Point2::new(gx, gy), in_effect),
            label: [cmd.linear_mps as f32, cmd.angular_radps as f32],
        });
    }
    if rows.is_empty() {
        bail!(
            "{} holds no teleop decisions with a goal (drive to a goal by keyboard while recording)",
            path.display()
        );
    }
    Ok(Demo {
        path: path.to_path_buf(),
        layout: InputLayout::Native,
        rows,
        label_next_row: false,
    })
}

/// Reads demonstration files; a folder stands for the `.csv` and `.mcap` files in it (sorted).
pub fn load_demos(paths: &[PathBuf], spec_for_native: Option<&LayoutSpec>) -> anyhow::Result<Vec<Demo>> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut inner: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading the folder {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "csv" || x == "mcap"))
                .collect();
            inner.sort();
            if inner.is_empty() {
                bail!("{} holds no .csv or .mcap demonstrations", p.display());
            }
            files.extend(inner);
        } else {
            files.push(p.clone());
        }
    }
    files
        .iter()
        .map(|f| {
            if f.extension().is_some_and(|x| x == "mcap") {
                let default = LayoutSpec::native(4, 7);
                return parse_mcap_demo(f, spec_for_native.unwrap_or(&default));
            }
            let text = std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
            parse_demo(&text, f, spec_for_native)
        })
        .collect()
}

/// One decision as [`NativeDemoWriter::push`] writes it.
#[derive(Debug, Clone, Copy)]
pub struct NativeRow<'a> {
    pub t_s: f64,
    pub goal_in_robot: Point2<f64>,
    /// The command in effect.
    pub cmd: VelocityCommand,
    /// The command to learn.
    pub label: VelocityCommand,
    pub ranges_m: &'a [f64],
    /// The native-memory columns (empty for a plain native file).
    pub seen_m: &'a [f64],
    pub sectors_m: &'a [f64],
}

/// Writes native demonstrations, one row per decision.
#[derive(Debug, Clone)]
pub struct NativeDemoWriter {
    text: String,
    rows: usize,
}

impl NativeDemoWriter {
    /// A file of `lanes` lanes; with `sectors > 0` every row also holds the memory-folded lanes
    /// and `sectors` side sectors ([`NativeDemoWriter::push`]).
    pub fn new(lanes: usize, sectors: usize) -> Self {
        let mut text = format!("{NATIVE_MAGIC},goal_x_m,goal_y_m,cmd_v_mps,cmd_w_radps,label_v_mps,label_w_radps");
        for k in 0..lanes {
            let _ = write!(text, ",range_{k}_m");
        }
        if sectors > 0 {
            for k in 0..lanes {
                let _ = write!(text, ",seen_{k}_m");
            }
            for k in 0..sectors {
                let _ = write!(text, ",sector_{k}_m");
            }
        }
        text.push('\n');
        Self { text, rows: 0 }
    }

    /// Appends one decision (give as many memory values as the header names; none for a
    /// plain native file).
    pub fn push(&mut self, row: &NativeRow) {
        let NativeRow {
            t_s,
            goal_in_robot,
            cmd,
            label,
            ranges_m,
            seen_m,
            sectors_m,
        } = *row;
        let _ = write!(
            self.text,
            "{t_s:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
            goal_in_robot.x, goal_in_robot.y, cmd.linear_mps, cmd.angular_radps, label.linear_mps, label.angular_radps
        );
        for r in ranges_m.iter().chain(seen_m).chain(sectors_m) {
            let r = if r.is_finite() { *r } else { 0.0 };
            let _ = write!(self.text, ",{r:.3}");
        }
        self.text.push('\n');
        self.rows += 1;
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn text(&self) -> &str {
        &self.text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn original_text(rows: usize) -> String {
        let mut s = String::from("time,goal_x,goal_y,linear_x,angular_z,yaw,deadends\n");
        for i in 0..rows {
            let _ = writeln!(
                s,
                "{i},0.5,{},0.1,{},1.57,360,360,340,320,300,280,260",
                9.0 - i as f64 * 0.01,
                i as f64 * 0.001
            );
        }
        s
    }

    #[test]
    fn original_windows_follow_make_history_data() {
        let d = parse_demo(&original_text(30), Path::new("a.csv"), None).unwrap();
        assert_eq!(d.rows.len(), 20);
        let spec = LayoutSpec::original(4);
        let w = d.windows(&spec).unwrap();
        // t in 3 .. 20 - 4 = 16 -> 13 windows.
        assert_eq!(w.len(), 13);
        // First window: rows 0..=3 (file rows 10..=13), label = row 4's command (file row 14).
        assert!((w[0].y[1] - 0.014).abs() < 1e-6, "{:?}", w[0].y);
        assert_eq!(w[0].x.len(), 48);
        assert!((w[0].x[0] - 1.0).abs() < 1e-6); // 360 / 360
        assert!((w[0].x[6] - 260.0 / 360.0).abs() < 1e-6);
        // goal_y block: 4 values after the dead-ends (28) and commands (8), after goal_x (4).
        assert!((w[0].x[40] - (9.0 - 0.10) as f32).abs() < 1e-5);
        assert!((w[0].x[44] - 1.57).abs() < 1e-6);
    }

    #[test]
    fn bad_cells_name_file_line_and_column() {
        let mut t = original_text(12);
        t.push_str("1,2,x,4,5,6,7,8,9,10,11,12,13\n");
        let e = parse_demo(&t, Path::new("bad.csv"), None).unwrap_err().to_string();
        assert!(
            e.contains("bad.csv:14") && e.contains("column 3") && e.contains("`x`"),
            "{e}"
        );
        let e = parse_demo("a,b\n1,2\n", Path::new("h.csv"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("h.csv") && e.contains("header"), "{e}");
        let e = parse_demo("", Path::new("e.csv"), None).unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
    }

    #[test]
    fn native_round_trip_and_labels_are_per_row() {
        let mut w = NativeDemoWriter::new(3, 0);
        for i in 0..6 {
            w.push(&NativeRow {
                t_s: i as f64 * 0.1,
                goal_in_robot: Point2::new(2.0, 0.5),
                cmd: VelocityCommand::new(0.1, 0.0),
                label: VelocityCommand::new(0.2, i as f64 * 0.1),
                ranges_m: &[1.0, 2.0, f64::NAN],
                seen_m: &[],
                sectors_m: &[],
            });
        }
        let d = parse_demo(w.text(), Path::new("n.csv"), None).unwrap();
        assert_eq!(d.layout, InputLayout::Native);
        let spec = LayoutSpec::native(4, 3);
        let s = d.windows(&spec).unwrap();
        assert_eq!(s.len(), 3);
        assert!((s[0].y[1] - 0.3).abs() < 1e-6);
        assert_eq!(&s[0].x[..3], &[1.0, 2.0, 0.0]);
        assert!(d.windows(&LayoutSpec::original(4)).is_err());
        assert!(parse_demo(w.text(), Path::new("n.csv"), Some(&LayoutSpec::native(4, 7))).is_err());
    }

    /// A native-memory layout of 2 steps, 3 lanes and one side sector a side (edges 0, 1, 2 rad).
    fn two_sector_spec() -> LayoutSpec {
        let mem = crate::nav::policy::il::MemorySpec {
            sector_edges_rad: vec![0.0, 1.0, 2.0],
            ..crate::nav::policy::il::MemorySpec::default()
        };
        LayoutSpec::native_memory(2, 3, mem)
    }

    #[test]
    fn native_memory_rows_read_the_memory_columns() {
        let spec = two_sector_spec();
        let mut w = NativeDemoWriter::new(3, spec.sectors());
        for i in 0..3 {
            w.push(&NativeRow {
                t_s: i as f64 * 0.1,
                goal_in_robot: Point2::new(2.0, 0.5),
                cmd: VelocityCommand::new(0.1, 0.0),
                label: VelocityCommand::new(0.2, 0.1),
                ranges_m: &[3.0, 3.0, 3.0],
                seen_m: &[3.0, 0.3, 3.0],
                sectors_m: &[1.5, 0.8, 1.5, 1.5],
            });
        }
        let d = parse_demo(w.text(), Path::new("m.csv"), Some(&spec)).unwrap();
        assert_eq!(d.layout, InputLayout::NativeMemory);
        let s = d.windows(&spec).unwrap();
        assert_eq!(s.len(), 2);
        // The lanes block holds the memory-folded lanes, then the sectors.
        assert_eq!(&s[0].x[..6], &[3.0, 0.3, 3.0, 3.0, 0.3, 3.0]);
        assert_eq!(&s[0].x[6..10], &[1.5, 0.8, 1.5, 1.5]);
        // The same file serves a native model (the raw ranges) ...
        let n = parse_demo(w.text(), Path::new("m.csv"), Some(&LayoutSpec::native(2, 3))).unwrap();
        assert_eq!(
            &n.windows(&LayoutSpec::native(2, 3)).unwrap()[0].x[..3],
            &[3.0, 3.0, 3.0]
        );
        // ... but a file without memory columns cannot feed a native-memory model.
        let mut plain = NativeDemoWriter::new(3, 0);
        plain.push(&NativeRow {
            t_s: 0.0,
            goal_in_robot: Point2::new(2.0, 0.5),
            cmd: VelocityCommand::STOP,
            label: VelocityCommand::STOP,
            ranges_m: &[1.0; 3],
            seen_m: &[],
            sectors_m: &[],
        });
        let e = parse_demo(plain.text(), Path::new("p.csv"), Some(&spec))
            .unwrap_err()
            .to_string();
        assert!(e.contains("p.csv") && e.contains("seen_"), "{e}");
    }

    #[test]
    fn a_mirrored_demonstration_is_the_one_recorded_in_the_mirrored_world() {
        let spec = two_sector_spec();
        // The same three decisions, recorded in a world and in its mirror image: an obstacle
        // ahead-left and one beside the robot on the left, the goal ahead-left, turning left.
        let record = |side: f64| {
            let mut w = NativeDemoWriter::new(3, spec.sectors());
            for i in 0..3 {
                let near = 0.3 + 0.1 * i as f64;
                let (seen, sectors) = if side > 0.0 {
                    ([3.0, near, 1.0], [1.5, 0.8, 1.2, 1.5])
                } else {
                    ([1.0, near, 3.0], [1.2, 1.5, 1.5, 0.8])
                };
                w.push(&NativeRow {
                    t_s: i as f64 * 0.1,
                    goal_in_robot: Point2::new(2.0, side * 0.5),
                    cmd: VelocityCommand::new(0.1, side * (0.05 + 0.01 * i as f64)),
                    label: VelocityCommand::new(0.2, side * 0.1),
                    ranges_m: &[3.0, 3.0, 3.0],
                    seen_m: &seen,
                    sectors_m: &sectors,
                });
            }
            parse_demo(w.text(), Path::new("m.csv"), Some(&spec)).unwrap()
        };
        let (world, mirror_world) = (record(1.0), record(-1.0));
        let mirrored = world.mirrored().unwrap().windows(&spec).unwrap();
        let expected = mirror_world.windows(&spec).unwrap();
        assert_eq!(mirrored.len(), expected.len());
        for (a, b) in mirrored.iter().zip(&expected) {
            assert_eq!(a.x, b.x);
            assert_eq!(a.y, b.y);
        }
        assert_ne!(world.windows(&spec).unwrap()[0].x, expected[0].x);
        // Mirroring twice gives the demonstration back.
        let twice = world.mirrored().unwrap().mirrored().unwrap().windows(&spec).unwrap();
        assert_eq!(twice[1].x, world.windows(&spec).unwrap()[1].x);
        // The original layout's state is in the world frame: no mirror image.
        let original = Demo {
            path: PathBuf::from("d3_s3.csv"),
            layout: InputLayout::OriginalGazebo,
            rows: world.rows.clone(),
            label_next_row: true,
        };
        assert!(original.mirrored().is_none());
    }

    #[test]
    fn teleop_decisions_of_a_session_log_become_native_rows() {
        use crate::app::recorder::synth;
        let dir = tempfile::tempdir().unwrap();
        // 2 s at 20 Hz from t = 0.05 s: teleop while t < 1 s (19 decisions), MORP-RB after; 5 lanes.
        let (path, _) = synth::recording(dir.path(), 2.0).unwrap();
        let spec = LayoutSpec::native(4, 5);
        let d = parse_mcap_demo(&path, &spec).unwrap();
        assert_eq!(d.rows.len(), 19);
        // The synthetic session commands (0.2, 0.3) throughout; the first row's command in
        // effect is the stop before the first decision.
        assert_eq!(d.rows[0].label, [0.2, 0.3]);
        assert_eq!(d.rows[0].step.command, [0.0, 0.0]);
        assert_eq!(d.rows[1].step.command, [0.2, 0.3]);
        let want = synth::lanes(0.05)[1].range_m as f32;
        assert!((d.rows[0].step.dead_ends[1] - want).abs() < 1e-5);
        assert_eq!(d.windows(&spec).unwrap().len(), 16);
        // A model of another lane count is refused with the reason.
        let e = parse_mcap_demo(&path, &LayoutSpec::native(4, 7))
            .unwrap_err()
            .to_string();
        assert!(e.contains("5 lanes"), "{e}");
    }

    #[test]
    fn the_original_files_give_the_documented_window_count() {
        let dir = Path::new("../shared/data/dpoom/demos");
        if !dir.is_dir() {
            eprintln!("skipped: {} is absent", dir.display());
            return;
        }
        let demos = load_demos(&[dir.to_path_buf()], None).unwrap();
        assert_eq!(demos.len(), 18);
        let spec = LayoutSpec::original(4);
        let n: usize = demos.iter().map(|d| d.windows(&spec).unwrap().len()).sum();
        assert_eq!(n, 23_072);
    }
}
