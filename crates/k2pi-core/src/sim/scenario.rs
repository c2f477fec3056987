//! Scenario files: the TOML description of a simulated drive (scene, trajectory,
//! proprioceptive sensors, receiver front end), parsed and validated.
//!
//! Every table accepts a fixed set of keys; an unknown key is an error that names the
//! key and lists the allowed ones, a value out of range names the key and its range.
//! The format is documented in `docs/scenarios.md`; the built-in files in
//! `crates/k2pi-core/scenarios/` are commented examples. Coordinates are world-frame
//! metres (x east, y north); angles a person types are degrees (`_deg`).

use crate::error::{K2piError, Result};

/// A world-frame point (x_m, y_m).
pub type Point = [f64; 2];

/// A rectangle of weak random ground scatterers.
#[derive(Debug, Clone, PartialEq)]
pub struct ClutterSpec {
    /// Area covered: [x_min_m, y_min_m, x_max_m, y_max_m].
    pub area_m: [f64; 4],
    /// Mean number of scatterers per square metre (Poisson-like, uniform positions).
    pub density_per_m2: f64,
    /// Ground reflectivity σ0 (m² of RCS per m² of ground); each scatterer gets an
    /// exponentially distributed RCS of mean σ0 / density.
    pub sigma0_m2_per_m2: f64,
}

/// A wall: a polyline (open fence or closed building outline) rendered as a dense
/// line of scatterers. Walls also occlude.
#[derive(Debug, Clone, PartialEq)]
pub struct WallSpec {
    /// Vertices; a building repeats none (it is closed implicitly).
    pub points: Vec<Point>,
    /// True for building outlines (the last vertex joins the first).
    pub closed: bool,
    /// Mean RCS per metre of wall (m²/m).
    pub rcs_per_m: f64,
    /// Distance between scatterers along the wall (m).
    pub spacing_m: f64,
    /// Wall height (m): scatterer heights are uniform in [0.3, min(height, 5)] m.
    pub height_m: f64,
    /// Whether the wall hides what is behind it.
    pub occludes: bool,
}

/// A group of trees: each tree is a cluster of scatterers in a disc.
#[derive(Debug, Clone, PartialEq)]
pub struct TreeSpec {
    pub positions: Vec<Point>,
    pub radius_m: f64,
    pub scatterers: usize,
    /// Total RCS of one tree (m²), shared among its scatterers.
    pub rcs_m2: f64,
    pub height_m: f64,
}

/// A group of parked cars: a few strong scatterers on each car's outline.
#[derive(Debug, Clone, PartialEq)]
pub struct CarSpec {
    /// (x_m, y_m, heading_deg clockwise from north) of each car.
    pub placements: Vec<[f64; 3]>,
    pub length_m: f64,
    pub width_m: f64,
    /// Total RCS of one car (m²).
    pub rcs_m2: f64,
}

/// A group of strong point reflectors (poles, road signs).
#[derive(Debug, Clone, PartialEq)]
pub struct PointSpec {
    pub positions: Vec<Point>,
    pub rcs_m2: f64,
    pub height_m: f64,
}

/// What a moving object looks like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoverKind {
    /// A car: scatterers on a 4.5 × 1.8 m outline.
    Car,
    /// A pedestrian: one weak scatterer.
    Pedestrian,
}

/// A moving object following a polyline at constant speed.
#[derive(Debug, Clone, PartialEq)]
pub struct MoverSpec {
    pub kind: MoverKind,
    pub waypoints: Vec<Point>,
    pub speed_mps: f64,
    /// Back to the first waypoint and round again (else back and forth).
    pub closed: bool,
    /// Total RCS (m²).
    pub rcs_m2: f64,
    /// Distance along the path at t = 0 (m).
    pub start_offset_m: f64,
}

/// A stop of the vehicle at a waypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopSpec {
    pub waypoint: usize,
    pub duration_s: f64,
}

/// The vehicle's drive.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectorySpec {
    pub waypoints: Vec<Point>,
    /// Closed loop (driven `laps` times) or an open path (driven once).
    pub closed: bool,
    pub laps: usize,
    pub speed_kmh: f64,
    pub turn_radius_m: f64,
    pub accel_mps2: f64,
    pub lateral_accel_mps2: f64,
    pub stops: Vec<StopSpec>,
    /// Heading (clockwise from north) of a stationary vehicle (one waypoint).
    pub heading_deg: f64,
    /// Duration of a stationary run (one waypoint), s.
    pub duration_s: f64,
}

/// Odometer model.
#[derive(Debug, Clone, PartialEq)]
pub struct OdometerSpec {
    pub rate_hz: f64,
    /// Relative scale error: measured distance = (1 + scale_error)·true distance.
    pub scale_error: f64,
    /// Random-walk noise: an increment of d metres gets N(0, (k·√d)²) metres.
    pub noise_m_per_sqrt_m: f64,
    /// Distance per encoder tick (m): increments are whole ticks.
    pub tick_m: f64,
}

/// Compass model.
#[derive(Debug, Clone, PartialEq)]
pub struct CompassSpec {
    pub rate_hz: f64,
    pub bias_deg: f64,
    /// Standard deviation of a per-seed draw added to `bias_deg` (degrees; 0 = the same bias in
    /// every seed): seeds then sample the bias as a filter's prior describes it.
    pub bias_std_deg: f64,
    pub noise_std_deg: f64,
    /// Standard deviation of the local magnetic disturbance (a smooth random field of
    /// position), degrees.
    pub disturbance_std_deg: f64,
    /// Correlation length of that field (m).
    pub disturbance_length_m: f64,
}

/// GPS model (the paper's reference).
#[derive(Debug, Clone, PartialEq)]
pub struct GpsSpec {
    pub rate_hz: f64,
    pub noise_std_m: f64,
}

/// Receiver front end between mixer and ADC.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontendSpec {
    /// Order of the Butterworth high-pass (range compensation) filter; 0 disables it.
    /// Order 2 rises 40 dB/decade, which compensates the R⁴ loss below the corner.
    pub highpass_order: u32,
    /// Range whose beat frequency is the high-pass corner (m).
    pub highpass_corner_m: f64,
    /// Electrical length of the circulator leakage path (m): sets its beat frequency.
    pub leakage_range_m: f64,
}

/// Per-seed random placement of the scene's discrete objects (`[scenario]`
/// `layout_jitter_m`, `layout_jitter_deg`).
///
/// Every building, wall, tree, parked car, pole and sign is moved rigidly, each by its
/// own draw from the scene's random stream: a rotation about its reference point (the
/// mean of a polygon's or polyline's vertices, a car's or tree's centre) uniform in
/// ±`max_rotation_deg`, then a translation uniform in a disc of radius `max_offset_m`.
/// The clutter (already random per seed), the movers (their paths are roads) and the
/// vehicle's trajectory are not moved. Why: with a fixed layout every seed of a scenario
/// sees the same structures from the same poses, so seeds are not independent Monte-Carlo
/// runs of the filter in that respect. (Measured in `park`: the layout is not what the
/// seeds' match errors share; see docs/scenarios.md.)
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LayoutJitter {
    /// Radius of the disc the offset of each object's reference point is drawn in (m).
    pub max_offset_m: f64,
    /// Bound of the uniform rotation of each object about its reference point (degrees).
    pub max_rotation_deg: f64,
}

impl LayoutJitter {
    /// Largest accepted `layout_jitter_m` (m): beyond that a layout is no longer the
    /// scenario's (objects would cross roads and each other).
    pub const MAX_OFFSET_M: f64 = 10.0;
    /// Largest accepted `layout_jitter_deg` (degrees).
    pub const MAX_ROTATION_DEG: f64 = 30.0;

    /// True when nothing is moved (both bounds 0).
    pub fn is_none(&self) -> bool {
        self.max_offset_m == 0.0 && self.max_rotation_deg == 0.0
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Optional cap on the run duration (s).
    pub duration_s: Option<f64>,
    /// Layout jitter (see [`LayoutJitter`]): 0 (the default) keeps every object where
    /// the file puts it.
    pub layout_jitter: LayoutJitter,
    pub clutter: Vec<ClutterSpec>,
    pub walls: Vec<WallSpec>,
    pub trees: Vec<TreeSpec>,
    pub cars: Vec<CarSpec>,
    pub points: Vec<PointSpec>,
    pub movers: Vec<MoverSpec>,
    pub trajectory: TrajectorySpec,
    pub odometer: OdometerSpec,
    pub compass: CompassSpec,
    pub gps: GpsSpec,
    pub frontend: FrontendSpec,
}

/// The built-in scenario files, embedded.
pub const BUILTIN: &[(&str, &str)] = &[
    ("park", include_str!("../../scenarios/park.toml")),
    ("street", include_str!("../../scenarios/street.toml")),
    ("field", include_str!("../../scenarios/field.toml")),
];

/// Names of the built-in scenarios.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

impl Scenario {
    /// A built-in scenario by name (`park`, `street`, `field`).
    pub fn builtin(name: &str) -> Result<Self> {
        match BUILTIN.iter().find(|(n, _)| *n == name) {
            Some((_, text)) => Self::from_toml_str(text),
            None => Err(K2piError::invalid(
                "scenario",
                format!(
                    "unknown built-in scenario '{name}'; built-in scenarios: {}",
                    builtin_names().join(", ")
                ),
            )),
        }
    }

    /// Parses and validates a scenario TOML document.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| K2piError::Parse {
            what: "scenario TOML".into(),
            message: e.to_string(),
        })?;
        let mut top = Reader::new("scenario", &doc);
        let mut name = String::from("custom");
        let mut description = String::new();
        let mut duration_s = None;
        let mut layout_jitter = LayoutJitter::default();
        if let Some(t) = top.table("scenario")? {
            let mut r = Reader::new("scenario.scenario", t);
            name = r.string("name", "custom")?;
            description = r.string("description", "")?;
            duration_s = r.opt_f64("duration_s", 1.0, 1.0e6)?;
            layout_jitter = LayoutJitter {
                max_offset_m: r.f64("layout_jitter_m", Some(0.0), 0.0, LayoutJitter::MAX_OFFSET_M)?,
                max_rotation_deg: r.f64("layout_jitter_deg", Some(0.0), 0.0, LayoutJitter::MAX_ROTATION_DEG)?,
            };
            r.finish()?;
        }
        let mut clutter = Vec::new();
        for (i, t) in top.array_of_tables("clutter")?.into_iter().enumerate() {
            let mut r = Reader::new(&format!("scenario.clutter[{i}]"), t);
            let area = r.floats("area_m", 4)?;
            let c = ClutterSpec {
                area_m: [area[0], area[1], area[2], area[3]],
                density_per_m2: r.f64("density_per_m2", Some(0.5), 0.0, 20.0)?,
                sigma0_m2_per_m2: r.f64("sigma0_m2_per_m2", Some(0.01), 0.0, 10.0)?,
            };
            r.finish()?;
            if !(area[2] > area[0] && area[3] > area[1]) {
                return Err(K2piError::invalid(
                    format!("scenario.clutter[{i}].area_m"),
                    "must be [x_min, y_min, x_max, y_max] with x_max > x_min and y_max > y_min",
                ));
            }
            let n = (area[2] - area[0]) * (area[3] - area[1]) * c.density_per_m2;
            if n > 5.0e6 {
                return Err(K2piError::out_of_range(
                    format!("scenario.clutter[{i}].density_per_m2"),
                    c.density_per_m2,
                    format!("area × density gives {n:.0} scatterers; at most 5e6 are allowed"),
                ));
            }
            clutter.push(c);
        }
        let mut walls = Vec::new();
        for (key, closed) in [("buildings", true), ("walls", false)] {
            for (i, t) in top.array_of_tables(key)?.into_iter().enumerate() {
                let mut r = Reader::new(&format!("scenario.{key}[{i}]"), t);
                let pts_key = if closed { "corners" } else { "points" };
                let points = r.points(pts_key, if closed { 3 } else { 2 })?;
                walls.push(WallSpec {
                    points,
                    closed,
                    rcs_per_m: r.f64("rcs_per_m", Some(1.0), 0.0, 1.0e4)?,
                    spacing_m: r.f64("spacing_m", Some(0.25), 0.02, 10.0)?,
                    height_m: r.f64("height_m", Some(if closed { 8.0 } else { 2.0 }), 0.1, 200.0)?,
                    occludes: r.bool("occludes", true)?,
                });
                r.finish()?;
            }
        }
        let mut trees = Vec::new();
        for (i, t) in top.array_of_tables("trees")?.into_iter().enumerate() {
            let mut r = Reader::new(&format!("scenario.trees[{i}]"), t);
            trees.push(TreeSpec {
                positions: r.points("positions", 1)?,
                radius_m: r.f64("radius_m", Some(2.5), 0.1, 30.0)?,
                scatterers: r.usize("scatterers", Some(25), 1, 2000)?,
                rcs_m2: r.f64("rcs_m2", Some(2.0), 0.0, 1.0e4)?,
                height_m: r.f64("height_m", Some(8.0), 0.5, 60.0)?,
            });
            r.finish()?;
        }
        let mut cars = Vec::new();
        for (i, t) in top.array_of_tables("cars")?.into_iter().enumerate() {
            let mut r = Reader::new(&format!("scenario.cars[{i}]"), t);
            let placements = r.triples("placements")?;
            cars.push(CarSpec {
                placements,
                length_m: r.f64("length_m", Some(4.5), 0.5, 30.0)?,
                width_m: r.f64("width_m", Some(1.8), 0.3, 5.0)?,
                rcs_m2: r.f64("rcs_m2", Some(20.0), 0.0, 1.0e4)?,
            });
            r.finish()?;
        }
        let mut points = Vec::new();
        for key in ["poles", "signs"] {
            for (i, t) in top.array_of_tables(key)?.into_iter().enumerate() {
                let mut r = Reader::new(&format!("scenario.{key}[{i}]"), t);
                let default_rcs = if key == "signs" { 30.0 } else { 3.0 };
                points.push(PointSpec {
                    positions: r.points("positions", 1)?,
                    rcs_m2: r.f64("rcs_m2", Some(default_rcs), 0.0, 1.0e5)?,
                    height_m: r.f64("height_m", Some(2.5), 0.0, 50.0)?,
                });
                r.finish()?;
            }
        }
        let mut movers = Vec::new();
        for (i, t) in top.array_of_tables("movers")?.into_iter().enumerate() {
            let path = format!("scenario.movers[{i}]");
            let mut r = Reader::new(&path, t);
            let kind = match r.string("kind", "car")?.as_str() {
                "car" => MoverKind::Car,
                "pedestrian" => MoverKind::Pedestrian,
                other => {
                    return Err(K2piError::invalid(
                        format!("{path}.kind"),
                        format!("unknown kind '{other}'; allowed: car, pedestrian"),
                    ));
                }
            };
            let default_rcs = if kind == MoverKind::Car { 20.0 } else { 0.5 };
            let default_speed = if kind == MoverKind::Car { 8.0 } else { 1.3 };
            movers.push(MoverSpec {
                kind,
                waypoints: r.points("waypoints", 2)?,
                speed_mps: r.f64("speed_mps", Some(default_speed), 0.0, 40.0)?,
                closed: r.bool("closed", false)?,
                rcs_m2: r.f64("rcs_m2", Some(default_rcs), 0.0, 1.0e4)?,
                start_offset_m: r.f64("start_offset_m", Some(0.0), 0.0, 1.0e6)?,
            });
            r.finish()?;
        }

        let Some(tt) = top.table("trajectory")? else {
            return Err(K2piError::invalid("scenario", "missing [trajectory] table"));
        };
        let mut r = Reader::new("scenario.trajectory", tt);
        let waypoints = r.points("waypoints", 1)?;
        let mut stops = Vec::new();
        for (i, st) in r.array_of_tables("stops")?.into_iter().enumerate() {
            let mut sr = Reader::new(&format!("scenario.trajectory.stops[{i}]"), st);
            let wp = sr.usize("waypoint", None, 0, waypoints.len().saturating_sub(1))?;
            stops.push(StopSpec {
                waypoint: wp,
                duration_s: sr.f64("duration_s", Some(5.0), 0.0, 3600.0)?,
            });
            sr.finish()?;
        }
        let trajectory = TrajectorySpec {
            closed: r.bool("closed", false)?,
            laps: r.usize("laps", Some(1), 1, 1000)?,
            speed_kmh: r.f64("speed_kmh", Some(12.0), 0.01, 15.0)?,
            turn_radius_m: r.f64("turn_radius_m", Some(6.0), 0.5, 100.0)?,
            accel_mps2: r.f64("accel_mps2", Some(0.8), 0.05, 5.0)?,
            lateral_accel_mps2: r.f64("lateral_accel_mps2", Some(1.5), 0.1, 10.0)?,
            heading_deg: r.f64("heading_deg", Some(90.0), -360.0, 360.0)?,
            duration_s: r.f64("duration_s", Some(60.0), 0.1, 1.0e6)?,
            stops,
            waypoints,
        };
        r.finish()?;
        if trajectory.laps > 1 && !trajectory.closed {
            return Err(K2piError::invalid(
                "scenario.trajectory.laps",
                "laps > 1 needs closed = true (an open path is driven once)",
            ));
        }
        if trajectory.closed && trajectory.waypoints.len() < 3 {
            return Err(K2piError::invalid(
                "scenario.trajectory.waypoints",
                "a closed loop needs at least 3 waypoints",
            ));
        }

        let odometer = match top.table("odometer")? {
            None => OdometerSpec::default(),
            Some(t) => {
                let d = OdometerSpec::default();
                let mut r = Reader::new("scenario.odometer", t);
                let o = OdometerSpec {
                    rate_hz: r.f64("rate_hz", Some(d.rate_hz), 1.0, 1000.0)?,
                    scale_error: r.f64("scale_error", Some(d.scale_error), -0.2, 0.2)?,
                    noise_m_per_sqrt_m: r.f64("noise_m_per_sqrt_m", Some(d.noise_m_per_sqrt_m), 0.0, 1.0)?,
                    tick_m: r.f64("tick_m", Some(d.tick_m), 1.0e-5, 1.0)?,
                };
                r.finish()?;
                o
            }
        };
        let compass = match top.table("compass")? {
            None => CompassSpec::default(),
            Some(t) => {
                let d = CompassSpec::default();
                let mut r = Reader::new("scenario.compass", t);
                let c = CompassSpec {
                    rate_hz: r.f64("rate_hz", Some(d.rate_hz), 0.1, 1000.0)?,
                    bias_deg: r.f64("bias_deg", Some(d.bias_deg), -180.0, 180.0)?,
                    bias_std_deg: r.f64("bias_std_deg", Some(d.bias_std_deg), 0.0, 45.0)?,
                    noise_std_deg: r.f64("noise_std_deg", Some(d.noise_std_deg), 0.0, 45.0)?,
                    disturbance_std_deg: r.f64("disturbance_std_deg", Some(d.disturbance_std_deg), 0.0, 45.0)?,
                    disturbance_length_m: r.f64("disturbance_length_m", Some(d.disturbance_length_m), 0.1, 1.0e4)?,
                };
                r.finish()?;
                c
            }
        };
        let gps = match top.table("gps")? {
            None => GpsSpec::default(),
            Some(t) => {
                let d = GpsSpec::default();
                let mut r = Reader::new("scenario.gps", t);
                let g = GpsSpec {
                    rate_hz: r.f64("rate_hz", Some(d.rate_hz), 0.01, 100.0)?,
                    noise_std_m: r.f64("noise_std_m", Some(d.noise_std_m), 0.0, 100.0)?,
                };
                r.finish()?;
                g
            }
        };
        let frontend = match top.table("frontend")? {
            None => FrontendSpec::default(),
            Some(t) => {
                let d = FrontendSpec::default();
                let mut r = Reader::new("scenario.frontend", t);
                let f = FrontendSpec {
                    highpass_order: r.usize("highpass_order", Some(d.highpass_order as usize), 0, 4)? as u32,
                    highpass_corner_m: r.f64("highpass_corner_m", Some(d.highpass_corner_m), 0.1, 1000.0)?,
                    leakage_range_m: r.f64("leakage_range_m", Some(d.leakage_range_m), 0.0, 5.0)?,
                };
                r.finish()?;
                f
            }
        };
        top.finish()?;
        Ok(Scenario {
            name,
            description,
            duration_s,
            layout_jitter,
            clutter,
            walls,
            trees,
            cars,
            points,
            movers,
            trajectory,
            odometer,
            compass,
            gps,
            frontend,
        })
    }
}

impl Default for OdometerSpec {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            scale_error: 0.01,
            noise_m_per_sqrt_m: 0.01,
            tick_m: 0.005,
        }
    }
}

impl Default for CompassSpec {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            bias_deg: 1.0,
            bias_std_deg: 0.0,
            noise_std_deg: 0.5,
            disturbance_std_deg: 1.0,
            disturbance_length_m: 20.0,
        }
    }
}

impl Default for GpsSpec {
    fn default() -> Self {
        Self {
            rate_hz: 1.0,
            noise_std_m: 1.5,
        }
    }
}

impl Default for FrontendSpec {
    fn default() -> Self {
        Self {
            highpass_order: 2,
            highpass_corner_m: 80.0,
            leakage_range_m: 0.3,
        }
    }
}

/// Reads the keys of one TOML table, remembering which keys it knows, so that
/// [`Reader::finish`] can reject the others by name with the full allowed list.
struct Reader<'a> {
    path: String,
    table: &'a toml::Table,
    known: Vec<&'static str>,
}

impl<'a> Reader<'a> {
    fn new(path: &str, table: &'a toml::Table) -> Self {
        Self {
            path: path.to_string(),
            table,
            known: Vec::new(),
        }
    }

    fn key_path(&self, key: &str) -> String {
        format!("{}.{key}", self.path)
    }

    fn get(&mut self, key: &'static str) -> Option<&'a toml::Value> {
        self.known.push(key);
        self.table.get(key)
    }

    fn type_error(&self, key: &str, expected: &str, got: &toml::Value) -> K2piError {
        K2piError::Parse {
            what: self.key_path(key),
            message: format!("expected {expected}, got {} ({got})", got.type_str()),
        }
    }

    fn number(&self, key: &str, v: &toml::Value) -> Result<f64> {
        match v {
            toml::Value::Integer(i) => Ok(*i as f64),
            toml::Value::Float(f) => Ok(*f),
            other => Err(self.type_error(key, "a number", other)),
        }
    }

    fn check_range(&self, key: &str, v: f64, min: f64, max: f64) -> Result<f64> {
        if !v.is_finite() || v < min || v > max {
            return Err(K2piError::out_of_range(
                self.key_path(key),
                v,
                format!("must be in [{min}, {max}]"),
            ));
        }
        Ok(v)
    }

    fn f64(&mut self, key: &'static str, default: Option<f64>, min: f64, max: f64) -> Result<f64> {
        match self.get(key) {
            None => default.ok_or_else(|| K2piError::invalid(self.key_path(key), "required key is missing")),
            Some(v) => {
                let x = self.number(key, v)?;
                self.check_range(key, x, min, max)
            }
        }
    }

    fn opt_f64(&mut self, key: &'static str, min: f64, max: f64) -> Result<Option<f64>> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => {
                let x = self.number(key, v)?;
                self.check_range(key, x, min, max).map(Some)
            }
        }
    }

    fn usize(&mut self, key: &'static str, default: Option<usize>, min: usize, max: usize) -> Result<usize> {
        match self.get(key) {
            None => default.ok_or_else(|| K2piError::invalid(self.key_path(key), "required key is missing")),
            Some(toml::Value::Integer(i)) => {
                if *i < min as i64 || *i > max as i64 {
                    return Err(K2piError::out_of_range(
                        self.key_path(key),
                        *i,
                        format!("must be an integer in [{min}, {max}]"),
                    ));
                }
                Ok(*i as usize)
            }
            Some(other) => Err(self.type_error(key, "an integer", other)),
        }
    }

    fn bool(&mut self, key: &'static str, default: bool) -> Result<bool> {
        match self.get(key) {
            None => Ok(default),
            Some(toml::Value::Boolean(b)) => Ok(*b),
            Some(other) => Err(self.type_error(key, "true or false", other)),
        }
    }

    fn string(&mut self, key: &'static str, default: &str) -> Result<String> {
        match self.get(key) {
            None => Ok(default.to_string()),
            Some(toml::Value::String(s)) => Ok(s.clone()),
            Some(other) => Err(self.type_error(key, "a string", other)),
        }
    }

    fn floats(&mut self, key: &'static str, n: usize) -> Result<Vec<f64>> {
        let Some(v) = self.get(key) else {
            return Err(K2piError::invalid(self.key_path(key), "required key is missing"));
        };
        let arr = v
            .as_array()
            .ok_or_else(|| self.type_error(key, &format!("an array of {n} numbers"), v))?;
        if arr.len() != n {
            return Err(K2piError::invalid(
                self.key_path(key),
                format!("expected {n} numbers, got {}", arr.len()),
            ));
        }
        let mut out = Vec::with_capacity(n);
        for x in arr {
            let f = self.number(key, x)?;
            out.push(self.check_range(key, f, -1.0e6, 1.0e6)?);
        }
        Ok(out)
    }

    fn tuples(&mut self, key: &'static str, width: usize, min_len: usize) -> Result<Vec<Vec<f64>>> {
        let Some(v) = self.get(key) else {
            return Err(K2piError::invalid(self.key_path(key), "required key is missing"));
        };
        let what = format!("an array of [{}] arrays", vec!["number"; width].join(", "));
        let arr = v.as_array().ok_or_else(|| self.type_error(key, &what, v))?;
        if arr.len() < min_len {
            return Err(K2piError::invalid(
                self.key_path(key),
                format!("needs at least {min_len} entries, got {}", arr.len()),
            ));
        }
        let mut out = Vec::with_capacity(arr.len());
        for (j, p) in arr.iter().enumerate() {
            let q = p.as_array().filter(|q| q.len() == width).ok_or_else(|| {
                K2piError::Parse {
                    what: format!("{}[{j}]", self.key_path(key)),
                    message: format!("expected an array of {width} numbers, got {p}"),
                }
            })?;
            let mut row = Vec::with_capacity(width);
            for x in q {
                let f = self.number(key, x)?;
                row.push(self.check_range(key, f, -1.0e6, 1.0e6)?);
            }
            out.push(row);
        }
        Ok(out)
    }

    fn points(&mut self, key: &'static str, min_len: usize) -> Result<Vec<Point>> {
        Ok(self
            .tuples(key, 2, min_len)?
            .into_iter()
            .map(|r| [r[0], r[1]])
            .collect())
    }

    fn triples(&mut self, key: &'static str) -> Result<Vec<[f64; 3]>> {
        Ok(self
            .tuples(key, 3, 1)?
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect())
    }

    fn table(&mut self, key: &'static str) -> Result<Option<&'a toml::Table>> {
        match self.get(key) {
            None => Ok(None),
            Some(toml::Value::Table(t)) => Ok(Some(t)),
            Some(other) => Err(self.type_error(key, "a table", other)),
        }
    }

    fn array_of_tables(&mut self, key: &'static str) -> Result<Vec<&'a toml::Table>> {
        match self.get(key) {
            None => Ok(Vec::new()),
            Some(toml::Value::Array(arr)) => {
                let mut out = Vec::with_capacity(arr.len());
                for (j, v) in arr.iter().enumerate() {
                    match v {
                        toml::Value::Table(t) => out.push(t),
                        other => {
                            return Err(K2piError::Parse {
                                what: format!("{}[{j}]", self.key_path(key)),
                                message: format!("expected a table ([[{key}]]), got {other}"),
                            });
                        }
                    }
                }
                Ok(out)
            }
            Some(other) => Err(self.type_error(key, &format!("an array of tables ([[{key}]])"), other)),
        }
    }

    /// Rejects every key of the table that was not read, naming it and the allowed keys.
    fn finish(self) -> Result<()> {
        for key in self.table.keys() {
            if !self.known.iter().any(|k| k == key) {
                let mut allowed = self.known.clone();
                allowed.dedup();
                return Err(K2piError::UnknownKey {
                    section: self.path.clone(),
                    key: key.clone(),
                    allowed: allowed.join(", "),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = "[trajectory]\nwaypoints = [[0, 0]]\nduration_s = 3\n";

    #[test]
    fn builtins_parse() {
        for name in builtin_names() {
            let s = Scenario::builtin(name).unwrap();
            assert_eq!(s.name, name);
        }
        assert!(Scenario::builtin("nope").unwrap_err().to_string().contains("park"));
    }

    #[test]
    fn minimal_parses_with_defaults() {
        let s = Scenario::from_toml_str(MINIMAL).unwrap();
        assert_eq!(s.trajectory.waypoints.len(), 1);
        assert_eq!(s.odometer, OdometerSpec::default());
    }

    #[test]
    fn unknown_key_is_named_with_allowed_keys() {
        let text = format!("{MINIMAL}[odometer]\nscale_eror = 0.1\n");
        let msg = Scenario::from_toml_str(&text).unwrap_err().to_string();
        assert!(msg.contains("scale_eror") && msg.contains("scale_error") && msg.contains("scenario.odometer"), "{msg}");
        let msg = Scenario::from_toml_str(&format!("{MINIMAL}[radar]\nx = 1\n")).unwrap_err().to_string();
        assert!(msg.contains("'radar'") && msg.contains("trajectory"), "{msg}");
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let text = "[trajectory]\nwaypoints = [[0, 0], [10, 0]]\nspeed_kmh = 40\n";
        let msg = Scenario::from_toml_str(text).unwrap_err().to_string();
        assert!(msg.contains("scenario.trajectory.speed_kmh") && msg.contains("[0.01, 15]"), "{msg}");
    }

    #[test]
    fn compass_bias_spread_defaults_to_zero_and_is_range_checked() {
        assert_eq!(Scenario::from_toml_str(MINIMAL).unwrap().compass.bias_std_deg, 0.0);
        let s = Scenario::from_toml_str(&format!("{MINIMAL}[compass]\nbias_std_deg = 2.0\n")).unwrap();
        assert_eq!(s.compass.bias_std_deg, 2.0);
        let msg = Scenario::from_toml_str(&format!("{MINIMAL}[compass]\nbias_std_deg = -1\n")).unwrap_err().to_string();
        assert!(msg.contains("scenario.compass.bias_std_deg"), "{msg}");
    }

    #[test]
    fn layout_jitter_defaults_to_none_and_bad_values_name_the_key() {
        let s = Scenario::from_toml_str(MINIMAL).unwrap();
        assert!(s.layout_jitter.is_none());
        let ok = Scenario::from_toml_str(&format!("[scenario]\nlayout_jitter_m = 1.5\nlayout_jitter_deg = 2\n{MINIMAL}")).unwrap();
        assert_eq!(ok.layout_jitter, LayoutJitter { max_offset_m: 1.5, max_rotation_deg: 2.0 });
        for (key, val, range) in [
            ("layout_jitter_m", "-0.5", "[0, 10]"),
            ("layout_jitter_m", "11", "[0, 10]"),
            ("layout_jitter_m", "nan", "[0, 10]"),
            ("layout_jitter_m", "inf", "[0, 10]"),
            ("layout_jitter_deg", "-1", "[0, 30]"),
            ("layout_jitter_deg", "45", "[0, 30]"),
            ("layout_jitter_deg", "nan", "[0, 30]"),
        ] {
            let text = format!("[scenario]\n{key} = {val}\n{MINIMAL}");
            let msg = Scenario::from_toml_str(&text).unwrap_err().to_string();
            assert!(msg.contains(&format!("scenario.scenario.{key}")) && msg.contains(range), "{key} = {val}: {msg}");
        }
        let msg = Scenario::from_toml_str(&format!("[scenario]\nlayout_jitter_m = \"1\"\n{MINIMAL}")).unwrap_err().to_string();
        assert!(msg.contains("layout_jitter_m") && msg.contains("number"), "{msg}");
        let msg = Scenario::from_toml_str(&format!("[scenario]\nlayout_jiter_m = 1\n{MINIMAL}")).unwrap_err().to_string();
        assert!(msg.contains("layout_jiter_m") && msg.contains("layout_jitter_m") && msg.contains("layout_jitter_deg"), "{msg}");
    }

    #[test]
    fn wrong_type_is_named() {
        let text = "[trajectory]\nwaypoints = [[0, 0], [10, \"a\"]]\n";
        let msg = Scenario::from_toml_str(text).unwrap_err().to_string();
        assert!(msg.contains("waypoints"), "{msg}");
    }
}
