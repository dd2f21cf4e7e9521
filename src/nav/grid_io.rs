//! Occupancy-grid file formats, as pure functions of bytes: ROS `map_server` maps (YAML +
//! PGM/PNG) and MovingAI `.map` grids, in both directions.
//!
//! Entry points: [`parse_map_server_yaml`] reads the YAML into [`MapServerMeta`];
//! [`decode_map_image`] (or [`decode_pgm`] / [`decode_png`]) turns the image bytes into an
//! [`OccupancyGrid`] with the YAML's thresholds; [`parse_movingai`] reads a `.map`;
//! [`encode_pgm`], [`encode_png`] and [`encode_map_server_yaml`] write a grid back so that
//! `map_server` (ROS 1 or 2) loads it unchanged. Reading and writing files is done by
//! `crate::app::maps`; every function here takes an `origin` string (the file name) that
//! error messages quote.
//!
//! Pixel interpretation follows ROS `map_server`'s `image_loader`: the channel average `c`
//! (alpha excluded) gives `p = (255 − c)/255` (or `c/255` with `negate`), `p > occupied_thresh`
//! is occupied and `p < free_thresh` free. Between the thresholds a cell is unknown in
//! `trinary` mode; in `scale` mode ROS would publish an intermediate probability, which a
//! trinary grid cannot hold, so those cells also become unknown (departure, documented). In
//! `raw` mode the pixel value is the ROS occupancy value itself (0..=100, anything else
//! unknown) and is thresholded at `free_thresh·100` / `occupied_thresh·100`.
//!
//! Image row 0 is the top of the map (largest y); grid storage has row 0 at the lowest y, so
//! rows are flipped on the way in and out. MovingAI text has the same top-down layout.

use thiserror::Error;
use yaml_rust2::{Yaml, YamlLoader};

use super::grid::{CellState, MapLimits, OccupancyGrid};
use super::raster::{self, Raster};

/// Why a map file could not be understood. `origin` is the file the bytes came from.
#[derive(Debug, Error, PartialEq)]
pub enum MapError {
    #[error("{origin}: not valid YAML: {message}")]
    Yaml { origin: String, message: String },
    #[error("{origin}: missing key `{key}`")]
    MissingKey { origin: String, key: String },
    #[error("{origin}: key `{key}` = {value}: {rule}")]
    BadValue {
        origin: String,
        key: String,
        value: String,
        rule: String,
    },
    #[error("{origin}: cannot decode image: {message}")]
    Image { origin: String, message: String },
    #[error("{origin}: bad MovingAI map: {message}")]
    MovingAi { origin: String, message: String },
}

/// How `map_server` turns pixels into occupancy (`mode:` in the YAML).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapMode {
    Trinary,
    Scale,
    Raw,
}

/// The contents of a `map_server` YAML file.
#[derive(Debug, Clone, PartialEq)]
pub struct MapServerMeta {
    /// The image path as written in the YAML (relative to the YAML's folder unless absolute).
    pub image: String,
    /// Meters per pixel.
    pub resolution_m: f64,
    /// World pose of the lower-left pixel's outer corner.
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    pub origin_yaw_rad: f64,
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
    pub mode: MapMode,
}

fn bad(origin: &str, key: &str, value: impl std::fmt::Display, rule: &str) -> MapError {
    MapError::BadValue {
        origin: origin.into(),
        key: key.into(),
        value: value.to_string(),
        rule: rule.into(),
    }
}

fn yaml_number(y: &Yaml) -> Option<f64> {
    match y {
        Yaml::Real(_) => y.as_f64(),
        Yaml::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn show(y: &Yaml) -> String {
    match y {
        Yaml::Real(s) | Yaml::String(s) => s.clone(),
        Yaml::Integer(i) => i.to_string(),
        Yaml::Boolean(b) => b.to_string(),
        Yaml::Null => "null".into(),
        other => format!("{other:?}"),
    }
}

/// Parses a `map_server` YAML document. `origin` names the file in errors.
///
/// Required: `image`, `resolution`, `origin`. Defaults as in `map_server`: `negate: 0`,
/// `occupied_thresh: 0.65`, `free_thresh: 0.196`, `mode: trinary`. A non-zero origin yaw is
/// rejected because [`MapLimits`] has no rotation.
pub fn parse_map_server_yaml(text: &str, origin: &str) -> Result<MapServerMeta, MapError> {
    let docs = YamlLoader::load_from_str(text).map_err(|e| MapError::Yaml {
        origin: origin.into(),
        message: e.to_string(),
    })?;
    let doc = docs.into_iter().next().unwrap_or(Yaml::Null);
    if doc.as_hash().is_none() {
        return Err(MapError::Yaml {
            origin: origin.into(),
            message: "the document is not a mapping".into(),
        });
    }
    let missing = |key: &str| MapError::MissingKey {
        origin: origin.into(),
        key: key.into(),
    };
    let number = |key: &str, default: Option<f64>| -> Result<f64, MapError> {
        let y = &doc[key];
        if y.is_badvalue() {
            return default.ok_or_else(|| missing(key));
        }
        match yaml_number(y) {
            Some(v) if v.is_finite() => Ok(v),
            _ => Err(bad(origin, key, show(y), "must be a finite number")),
        }
    };

    let image = match &doc["image"] {
        Yaml::String(s) if !s.trim().is_empty() => s.trim().to_string(),
        Yaml::BadValue => return Err(missing("image")),
        other => return Err(bad(origin, "image", show(other), "must be a file name")),
    };
    let resolution_m = number("resolution", None)?;
    if resolution_m <= 0.0 {
        return Err(bad(
            origin,
            "resolution",
            resolution_m,
            "must be a positive number of meters per pixel",
        ));
    }
    let origin_list = match &doc["origin"] {
        Yaml::Array(a) => a,
        Yaml::BadValue => return Err(missing("origin")),
        other => return Err(bad(origin, "origin", show(other), "must be a list [x, y, yaw]")),
    };
    let parts: Option<Vec<f64>> = origin_list.iter().map(yaml_number).collect();
    let parts = match parts {
        Some(p) if p.len() == 3 && p.iter().all(|v| v.is_finite()) => p,
        _ => {
            let shown: Vec<String> = origin_list.iter().map(show).collect();
            return Err(bad(
                origin,
                "origin",
                format!("[{}]", shown.join(", ")),
                "must be three finite numbers [x, y, yaw]",
            ));
        }
    };
    if parts[2].abs() > 1e-9 {
        return Err(bad(
            origin,
            "origin",
            format!("[{}, {}, {}]", parts[0], parts[1], parts[2]),
            "a rotated map (yaw != 0) is not supported",
        ));
    }
    let negate = match &doc["negate"] {
        Yaml::BadValue => false,
        Yaml::Integer(0) | Yaml::Boolean(false) => false,
        Yaml::Integer(1) | Yaml::Boolean(true) => true,
        other => return Err(bad(origin, "negate", show(other), "must be 0 or 1")),
    };
    let occupied_thresh = number("occupied_thresh", Some(0.65))?;
    let free_thresh = number("free_thresh", Some(0.196))?;
    if !(0.0..=1.0).contains(&occupied_thresh) {
        return Err(bad(origin, "occupied_thresh", occupied_thresh, "must be within [0, 1]"));
    }
    if !(0.0..=1.0).contains(&free_thresh) || free_thresh > occupied_thresh {
        return Err(bad(
            origin,
            "free_thresh",
            free_thresh,
            &format!("must be within [0, occupied_thresh = {occupied_thresh}]"),
        ));
    }
    let mode = match &doc["mode"] {
        Yaml::BadValue => MapMode::Trinary,
        Yaml::String(s) => match s.as_str() {
            "trinary" => MapMode::Trinary,
            "scale" => MapMode::Scale,
            "raw" => MapMode::Raw,
            _ => return Err(bad(origin, "mode", s, "must be trinary, scale or raw")),
        },
        other => return Err(bad(origin, "mode", show(other), "must be trinary, scale or raw")),
    };
    Ok(MapServerMeta {
        image,
        resolution_m,
        origin_x_m: parts[0],
        origin_y_m: parts[1],
        origin_yaw_rad: parts[2],
        negate,
        occupied_thresh,
        free_thresh,
        mode,
    })
}

/// Classifies one pixel the way `map_server` does. `value` is the channel average (0..=255).
/// Alpha only matters to ROS between the thresholds, where the result is unknown anyway.
fn classify(value: f64, meta: &MapServerMeta) -> CellState {
    if meta.mode == MapMode::Raw {
        // Raw: the (possibly negated) pixel is the occupancy value in percent.
        let v = if meta.negate { 255.0 - value } else { value };
        return if !(0.0..=100.0).contains(&v) {
            CellState::Unknown
        } else if v >= meta.occupied_thresh * 100.0 {
            CellState::Occupied
        } else if v <= meta.free_thresh * 100.0 {
            CellState::Free
        } else {
            CellState::Unknown
        };
    }
    let p = if meta.negate {
        value / 255.0
    } else {
        (255.0 - value) / 255.0
    };
    if p > meta.occupied_thresh {
        CellState::Occupied
    } else if p < meta.free_thresh {
        CellState::Free
    } else {
        // Trinary: unknown. Scale: an intermediate probability (or transparent in ROS), which a
        // trinary grid cannot hold, so unknown as well.
        CellState::Unknown
    }
}

/// Decodes a map image (PGM or PNG, detected from its bytes) with the YAML's settings.
pub fn decode_map_image(bytes: &[u8], meta: &MapServerMeta, origin: &str) -> Result<OccupancyGrid, MapError> {
    grid_from_raster(raster::decode(bytes, origin), meta, origin)
}

/// Decodes a PGM (P2 or P5) map image.
pub fn decode_pgm(bytes: &[u8], meta: &MapServerMeta, origin: &str) -> Result<OccupancyGrid, MapError> {
    grid_from_raster(raster::decode_pgm(bytes, origin), meta, origin)
}

/// Decodes a PNG map image.
pub fn decode_png(bytes: &[u8], meta: &MapServerMeta, origin: &str) -> Result<OccupancyGrid, MapError> {
    grid_from_raster(raster::decode_png(bytes, origin), meta, origin)
}

/// Classifies every pixel (gray, or the mean of R, G and B, on a 0..=255 scale) with the
/// YAML's thresholds; image row 0 is the top, grid row 0 the bottom.
fn grid_from_raster(
    img: Result<Raster, raster::RasterError>,
    meta: &MapServerMeta,
    origin: &str,
) -> Result<OccupancyGrid, MapError> {
    let img = img.map_err(|e| MapError::Image {
        origin: origin.into(),
        message: e.to_string(),
    })?;
    let (w, h) = (img.width, img.height);
    let limits = MapLimits::new(w, h, meta.resolution_m, meta.origin_x_m, meta.origin_y_m);
    let mut cells = vec![CellState::Unknown; w * h];
    for y in 0..h {
        let row = &mut cells[(h - 1 - y) * w..(h - y) * w];
        for (x, cell) in row.iter_mut().enumerate() {
            *cell = classify(img.gray_255(x, y), meta);
        }
    }
    // Length matches by construction.
    OccupancyGrid::from_cells(limits, cells).ok_or_else(|| MapError::Image {
        origin: origin.into(),
        message: "internal size mismatch".into(),
    })
}

/// Pixel values written for each state, as `map_saver` writes them (trinary, negate 0).
pub fn pixel_of(state: CellState) -> u8 {
    match state {
        CellState::Free => 254,
        CellState::Occupied => 0,
        CellState::Unknown => 205,
    }
}

/// The grid's pixels from the top image row down, in `map_saver`'s trinary convention.
fn gray_pixels(grid: &OccupancyGrid) -> Vec<u8> {
    let (w, h) = (grid.width(), grid.height());
    let cells = grid.cells();
    let mut out = Vec::with_capacity(w * h);
    for row in (0..h).rev() {
        out.extend(cells[row * w..(row + 1) * w].iter().map(|s| pixel_of(*s)));
    }
    out
}

/// Encodes a grid as a binary PGM (P5) in `map_saver`'s trinary convention.
pub fn encode_pgm(grid: &OccupancyGrid) -> Vec<u8> {
    let (w, h) = (grid.width(), grid.height());
    let mut out = format!(
        "P5\n# dpoom occupancy grid, {} m/pixel\n{w} {h}\n255\n",
        grid.resolution_m()
    )
    .into_bytes();
    out.extend(gray_pixels(grid));
    out
}

/// Encodes a grid as an 8-bit grayscale PNG in `map_saver`'s trinary convention.
pub fn encode_png(grid: &OccupancyGrid) -> Result<Vec<u8>, MapError> {
    raster::encode_png(grid.width(), grid.height(), 1, &gray_pixels(grid)).map_err(|e| MapError::Image {
        origin: "<encoder>".into(),
        message: e.to_string(),
    })
}

/// The YAML that makes `map_server` load an image written by [`encode_pgm`]/[`encode_png`].
pub fn encode_map_server_yaml(grid: &OccupancyGrid, image_name: &str) -> String {
    let l = grid.limits();
    format!(
        "image: {image_name}\nmode: trinary\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        fmt_f64(l.resolution_m),
        fmt_f64(l.origin_x_m),
        fmt_f64(l.origin_y_m)
    )
}

/// Shortest text that parses back to the same f64, always with a decimal point (a YAML real).
fn fmt_f64(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

/// Parses a MovingAI benchmark `.map` (`type octile`, `height H`, `width W`, `map`, then `H`
/// rows). `.`, `G` and `S` are passable, everything else is blocked. The grid gets 1 m cells
/// at origin (0, 0); the file's first row is the top (largest y), so file cell `(x, y)` is grid
/// cell `(x, H − 1 − y)`.
pub fn parse_movingai(text: &str, origin: &str) -> Result<OccupancyGrid, MapError> {
    let err = |message: String| MapError::MovingAi {
        origin: origin.into(),
        message,
    };
    let mut lines = text.lines().enumerate();
    let mut header_value = |key: &str| -> Result<String, MapError> {
        let (n, line) = lines
            .next()
            .ok_or_else(|| err(format!("file ends before the `{key}` line")))?;
        let line = line.trim();
        let mut parts = line.split_whitespace();
        if parts.next() != Some(key) {
            return Err(err(format!("line {}: expected `{key}`, found {line:?}", n + 1)));
        }
        Ok(parts.collect::<Vec<_>>().join(" "))
    };
    let kind = header_value("type")?;
    if kind != "octile" {
        return Err(err(format!("type {kind:?} is not supported (only octile)")));
    }
    let parse_dim = |key: &str, v: String| -> Result<usize, MapError> {
        v.parse::<usize>()
            .ok()
            .filter(|d| *d > 0 && *d <= 100_000)
            .ok_or_else(|| err(format!("{key} {v:?} is not a positive integer")))
    };
    let height = parse_dim("height", header_value("height")?)?;
    let width = parse_dim("width", header_value("width")?)?;
    let rest = header_value("map")?;
    if !rest.is_empty() {
        return Err(err(format!("unexpected text after `map`: {rest:?}")));
    }
    let mut cells = vec![CellState::Occupied; width * height];
    let mut rows_read = 0;
    for (n, line) in lines {
        let line = line.trim_end_matches('\r');
        if rows_read == height {
            if line.trim().is_empty() {
                continue;
            }
            return Err(err(format!(
                "line {}: more than the {height} rows the header declares",
                n + 1
            )));
        }
        if line.len() != width {
            return Err(err(format!(
                "line {}: row {rows_read} has {} characters, the header declares width {width}",
                n + 1,
                line.chars().count()
            )));
        }
        let row = height - 1 - rows_read;
        for (x, b) in line.bytes().enumerate() {
            cells[row * width + x] = match b {
                b'.' | b'G' | b'S' => CellState::Free,
                _ => CellState::Occupied,
            };
        }
        rows_read += 1;
    }
    if rows_read != height {
        return Err(err(format!(
            "only {rows_read} of the {height} rows the header declares (truncated?)"
        )));
    }
    let limits = MapLimits::new(width, height, 1.0, 0.0, 0.0);
    OccupancyGrid::from_cells(limits, cells).ok_or_else(|| err("internal size mismatch".into()))
}

/// Encodes a grid as a MovingAI map: free `.`, occupied `@`, unknown `?` (blocked on reload).
pub fn encode_movingai(grid: &OccupancyGrid) -> String {
    let (w, h) = (grid.width(), grid.height());
    let mut s = format!("type octile\nheight {h}\nwidth {w}\nmap\n");
    let cells = grid.cells();
    for row in (0..h).rev() {
        s.extend(cells[row * w..(row + 1) * w].iter().map(|c| match c {
            CellState::Free => '.',
            CellState::Occupied => '@',
            CellState::Unknown => '?',
        }));
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::grid::Cell;

    const YAML: &str = "image: m.pgm\nresolution: 0.05\norigin: [-1.5, 2, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

    fn meta() -> MapServerMeta {
        parse_map_server_yaml(YAML, "m.yaml").unwrap()
    }

    #[test]
    fn yaml_keys_and_defaults() {
        let m = meta();
        assert_eq!(m.image, "m.pgm");
        assert_eq!((m.resolution_m, m.origin_x_m, m.origin_y_m), (0.05, -1.5, 2.0));
        assert_eq!(m.mode, MapMode::Trinary);
        let m = parse_map_server_yaml(
            "image: a.png\nresolution: 1\norigin: [0, 0, 0]\nnegate: 1\nmode: raw\n",
            "a.yaml",
        )
        .unwrap();
        assert!(m.negate);
        assert_eq!((m.occupied_thresh, m.free_thresh, m.mode), (0.65, 0.196, MapMode::Raw));
    }

    #[test]
    fn yaml_errors_name_file_key_and_value() {
        let cases = [
            (
                "image: a.pgm\nresolution: -0.05\norigin: [0,0,0]\n",
                "resolution",
                "-0.05",
            ),
            ("image: a.pgm\norigin: [0,0,0]\n", "resolution", "missing"),
            ("resolution: 0.05\norigin: [0,0,0]\n", "image", "missing"),
            ("image: a.pgm\nresolution: 0.05\norigin: [0,0]\n", "origin", "[0, 0]"),
            ("image: a.pgm\nresolution: 0.05\norigin: [0,0,0.5]\n", "origin", "yaw"),
            (
                "image: a.pgm\nresolution: 0.05\norigin: [0,0,0]\nmode: fuzzy\n",
                "mode",
                "fuzzy",
            ),
            (
                "image: a.pgm\nresolution: 0.05\norigin: [0,0,0]\nfree_thresh: 0.9\n",
                "free_thresh",
                "0.9",
            ),
            ("image: [a\n", "YAML", ""),
        ];
        for (text, key, value) in cases {
            let e = parse_map_server_yaml(text, "bad.yaml").unwrap_err().to_string();
            assert!(e.contains("bad.yaml") && e.contains(key) && e.contains(value), "{e}");
        }
    }

    #[test]
    fn pgm_rows_are_flipped_and_thresholded() {
        // 3 x 2 image, top row: occupied, free, unknown; bottom row: free, free, occupied.
        let mut bytes = b"P5\n3 2\n255\n".to_vec();
        bytes.extend([0u8, 254, 205, 254, 255, 10]);
        let g = decode_pgm(&bytes, &meta(), "m.pgm").unwrap();
        assert_eq!((g.width(), g.height()), (3, 2));
        assert_eq!(g.get(Cell::new(0, 1)), Some(CellState::Occupied));
        assert_eq!(g.get(Cell::new(1, 1)), Some(CellState::Free));
        assert_eq!(g.get(Cell::new(2, 1)), Some(CellState::Unknown));
        assert_eq!(g.get(Cell::new(2, 0)), Some(CellState::Occupied));
        assert_eq!(g.limits().origin_x_m, -1.5);
        // negate swaps free and occupied.
        let mut m = meta();
        m.negate = true;
        let g = decode_map_image(&bytes, &m, "m.pgm").unwrap();
        assert_eq!(g.get(Cell::new(0, 1)), Some(CellState::Free));
        assert_eq!(g.get(Cell::new(1, 1)), Some(CellState::Occupied));
    }

    #[test]
    fn raw_mode_reads_percentages() {
        let mut bytes = b"P5\n4 1\n255\n".to_vec();
        bytes.extend([0u8, 100, 50, 255]);
        let mut m = meta();
        m.mode = MapMode::Raw;
        let g = decode_pgm(&bytes, &m, "r.pgm").unwrap();
        let s: Vec<CellState> = g.cells().to_vec();
        assert_eq!(
            s,
            vec![
                CellState::Free,
                CellState::Occupied,
                CellState::Unknown,
                CellState::Unknown
            ]
        );
    }

    #[test]
    fn truncated_and_garbage_images_are_errors_naming_the_file() {
        let mut bytes = b"P5\n30 20\n255\n".to_vec();
        bytes.extend([254u8; 100]);
        let e = decode_pgm(&bytes, &meta(), "short.pgm").unwrap_err().to_string();
        assert!(e.contains("short.pgm"), "{e}");
        let e = decode_map_image(b"hello world", &meta(), "junk.pgm")
            .unwrap_err()
            .to_string();
        assert!(e.contains("junk.pgm"), "{e}");
        let e = decode_png(b"P5\n1 1\n255\n\x00", &meta(), "x.png")
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.png"), "{e}");
    }

    fn sample_grid() -> OccupancyGrid {
        let mut g = OccupancyGrid::new(MapLimits::new(5, 3, 0.05, -1.25, 0.5), CellState::Free);
        g.set(Cell::new(0, 0), CellState::Occupied);
        g.set(Cell::new(4, 2), CellState::Unknown);
        g.set(Cell::new(2, 1), CellState::Occupied);
        g
    }

    #[test]
    fn pgm_png_and_yaml_round_trip() {
        let g = sample_grid();
        let m = parse_map_server_yaml(&encode_map_server_yaml(&g, "x.pgm"), "x.yaml").unwrap();
        assert_eq!(m.image, "x.pgm");
        assert_eq!(decode_map_image(&encode_pgm(&g), &m, "x.pgm").unwrap(), g);
        assert_eq!(decode_map_image(&encode_png(&g).unwrap(), &m, "x.png").unwrap(), g);
    }

    #[test]
    fn movingai_parses_passable_letters_and_flips() {
        let text = "type octile\nheight 2\nwidth 4\nmap\n.GS@\nT.W.\n";
        let g = parse_movingai(text, "a.map").unwrap();
        // File row 0 is the top: grid row 1.
        let top: Vec<CellState> = (0..4).map(|c| g.get(Cell::new(c, 1)).unwrap()).collect();
        assert_eq!(
            top,
            vec![CellState::Free, CellState::Free, CellState::Free, CellState::Occupied]
        );
        let bottom: Vec<CellState> = (0..4).map(|c| g.get(Cell::new(c, 0)).unwrap()).collect();
        assert_eq!(
            bottom,
            vec![
                CellState::Occupied,
                CellState::Free,
                CellState::Occupied,
                CellState::Free
            ]
        );
        let again = parse_movingai(&encode_movingai(&g), "b.map").unwrap();
        assert_eq!(again, g);
    }

    #[test]
    fn movingai_errors() {
        for (text, needle) in [
            ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", "only 2 of the 3"),
            ("type octile\nheight 1\nwidth 2\nmap\n...\n", "width 2"),
            ("type hex\nheight 1\nwidth 1\nmap\n.\n", "hex"),
            ("type octile\nheight x\nwidth 1\nmap\n.\n", "height"),
            ("type octile\nwidth 1\n", "expected `height`"),
        ] {
            let e = parse_movingai(text, "m.map").unwrap_err().to_string();
            assert!(e.contains("m.map") && e.contains(needle), "{e}");
        }
    }
}
