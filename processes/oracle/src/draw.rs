//! Pictures of a rollout for the person who compares two of them: the geometry of what the
//! simulator did ([`BallScene`], [`GraspScene`], computed from the run's messages with the task
//! crates' own functions), laid out as a [`Figure`] of simple shapes in world coordinates, and
//! rendered as SVG (the web page) or as characters (the terminal).
//!
//! * Ball: the landscape h(x), both arm bases, the goal (s, h(s)), the arm at release (three
//!   links from the base at the executed joint angles), the ball's flight
//!   ([`prefhrl_ball::fly`]) to its hit point, and the miss Δp from the hit point to the goal.
//! * Grasp: the object and the hand before the grasp (the palm at the pre-grasp pose, fingers in
//!   the grasp type's open preshape) and after the hold (the palm lifted, fingers at their
//!   closed angles, the object where the simulator left it), each from the side (x–z) and from
//!   above (x–y).

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use prefhrl_ball::{BallOption, BallParams, Landing};
use prefhrl_grasp::hand::{DISTAL_LENGTH, LINK_THICKNESS, LINK_WIDTH, PALM_HALF_EXTENTS, PROXIMAL_LENGTH, finger_link_poses};
use prefhrl_grasp::{GraspParams, GraspType, ObjectPose, ObjectShape};
use prefhrl_protocol::{GroundTruth, MAX_VIEW_DIM};
use std::fmt::Write as _;

/// Why a rollout cannot be drawn.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DrawError {
    #[error("option {0} is not an option of this task")]
    Option(u32),
    #[error("executed ω has {got} entries, the task needs {need}")]
    OmegaLen { got: u32, need: usize },
    #[error("object id {0} is not one of the task's objects")]
    Object(f64),
    #[error("the throw cannot be computed: {0}")]
    Ball(String),
}

/// How a shape is painted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    pub stroke: &'static str,
    pub fill: &'static str,
    /// Stroke width, px.
    pub width: f64,
    pub dashed: bool,
    pub opacity: f64,
    /// The character the text rendering uses.
    pub glyph: char,
}

const fn style(stroke: &'static str, fill: &'static str, width: f64, glyph: char) -> Style {
    Style { stroke, fill, width, dashed: false, opacity: 1.0, glyph }
}

const GROUND: Style = style("#6b4f2a", "#d8c7a0", 1.5, '#');
const BASE: Style = style("#333333", "#999999", 1.0, 'B');
const BASE_IDLE: Style = Style { opacity: 0.35, glyph: 'b', ..BASE };
const ARM: Style = style("#1f4e9c", "none", 5.0, '=');
const JOINT: Style = style("#1f4e9c", "#ffffff", 1.5, 'o');
const FLIGHT: Style = Style { dashed: true, ..style("#c0392b", "none", 2.0, '.') };
const HIT: Style = style("#c0392b", "#c0392b", 1.5, 'X');
const GOAL: Style = style("#117a2e", "#2ecc71", 2.0, 'G');
const MISS: Style = Style { dashed: true, ..style("#117a2e", "none", 1.5, '-') };
const TABLE: Style = style("#6b4f2a", "#e8dcc0", 1.0, '_');
const OBJECT_BEFORE: Style = Style { opacity: 0.35, ..style("#8a5a00", "#f5b041", 1.0, ':') };
const OBJECT: Style = Style { opacity: 0.85, ..style("#8a5a00", "#f5b041", 1.5, '@') };
const OBJECT_OUTLINE: Style = Style { dashed: true, fill: "none", ..style("#8a5a00", "none", 1.5, '@') };
const PALM: Style = Style { opacity: 0.8, ..style("#1f4e9c", "#85a9e0", 1.0, 'H') };
const FINGER: Style = Style { opacity: 0.9, ..style("#1f4e9c", "#4a78c2", 1.0, 'h') };
const PATH: Style = Style { dashed: true, ..style("#1f4e9c", "none", 1.0, '\'') };
const TEXT: Style = style("#222222", "#222222", 0.0, ' ');

/// One shape in world coordinates (x right, y up).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Polyline { points: Vec<[f64; 2]>, style: Style, id: Option<String> },
    Polygon { points: Vec<[f64; 2]>, style: Style },
    /// A dot of radius `r_px` pixels.
    Dot { at: [f64; 2], r_px: f64, style: Style, id: Option<String> },
    Label { at: [f64; 2], text: String, style: Style },
}

/// A panel: a window onto world coordinates and the shapes in it, with a caption.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub caption: String,
    /// World window: x range, y range.
    pub x: [f64; 2],
    pub y: [f64; 2],
    pub shapes: Vec<Shape>,
}

impl Panel {
    /// World → pixel in a panel `w` pixels wide (uniform scale, y down).
    pub fn to_px(&self, w: f64, p: [f64; 2]) -> [f64; 2] {
        let s = w / (self.x[1] - self.x[0]);
        [(p[0] - self.x[0]) * s, (self.y[1] - p[1]) * s]
    }

    /// Height in pixels of the panel `w` pixels wide.
    pub fn height_px(&self, w: f64) -> f64 {
        w * (self.y[1] - self.y[0]) / (self.x[1] - self.x[0])
    }
}

/// Panels laid out in a grid of `columns`.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub columns: usize,
    pub panels: Vec<Panel>,
}

// ---------------------------------------------------------------------------------------------
// Ball

/// Everything drawn of one throw.
#[derive(Debug, Clone, PartialEq)]
pub struct BallScene {
    pub option: BallOption,
    /// Context s: the goal's x.
    pub s: f64,
    pub goal: [f64; 2],
    /// Base, elbow joints and end effector at release.
    pub arm: [[f64; 2]; 4],
    pub release: [f64; 2],
    pub velocity: [f64; 2],
    /// The flight sampled from release to landing.
    pub flight: Vec<[f64; 2]>,
    pub hit: [f64; 2],
    pub landing: Landing,
}

/// The throw of executed ω (q, q̇) from `option`'s base at context s.
pub fn ball_scene(params: &BallParams, option: u32, omega: &[f64], s: f64) -> Result<BallScene, DrawError> {
    let opt = BallOption::from_index(option as usize).map_err(|_| DrawError::Option(option))?;
    if omega.len() < 6 {
        return Err(DrawError::OmegaLen { got: omega.len() as u32, need: 6 });
    }
    let mut w = [0.0; 6];
    w.copy_from_slice(&omega[..6]);
    if let Some(bad) = w.iter().chain([&s]).find(|v| !v.is_finite()) {
        return Err(DrawError::Ball(format!("non-finite value {bad}")));
    }
    let (release, velocity) = prefhrl_ball::release_state(params, opt, &w);
    let th = prefhrl_ball::link_angles(&[w[0], w[1], w[2]]);
    let mut arm = [params.base(opt); 4];
    for i in 0..3 {
        arm[i + 1] = [arm[i][0] + params.link_lengths[i] * th[i].cos(), arm[i][1] + params.link_lengths[i] * th[i].sin()];
    }
    let f = prefhrl_ball::fly(params, release, velocity);
    let n = 96;
    let flight = (0..=n)
        .map(|k| {
            let t = f.time * k as f64 / n as f64;
            [release[0] + velocity[0] * t, release[1] + velocity[1] * t - 0.5 * params.gravity * t * t]
        })
        .collect();
    Ok(BallScene { option: opt, s, goal: params.goal(s), arm, release, velocity, flight, hit: f.hit, landing: f.landing })
}

/// The figure of a throw: one panel over the whole landscape.
pub fn ball_figure(params: &BallParams, scene: &BallScene) -> Figure {
    let land = &params.landscape;
    let apex = scene.flight.iter().map(|p| p[1]).fold(scene.release[1], f64::max);
    let top = (apex + 0.6).clamp(4.5, 16.0);
    let (x0, x1) = (land.x_min - 0.5, land.x_max + 0.5);
    let bottom = -land.height_bound() - 0.8;
    let mut shapes = Vec::new();
    let n = 280;
    let ground: Vec<[f64; 2]> = (0..=n)
        .map(|k| {
            let x = land.x_min + (land.x_max - land.x_min) * k as f64 / n as f64;
            [x, land.height(x)]
        })
        .collect();
    let mut fill = ground.clone();
    fill.push([land.x_max, bottom]);
    fill.push([land.x_min, bottom]);
    shapes.push(Shape::Polygon { points: fill, style: GROUND });
    shapes.push(Shape::Polyline { points: ground, style: GROUND, id: None });
    for o in BallOption::ALL {
        let b = params.base(o);
        let st = if o == scene.option { BASE } else { BASE_IDLE };
        shapes.push(Shape::Polygon { points: vec![[b[0] - 0.35, bottom + 0.1], [b[0] + 0.35, bottom + 0.1], [b[0] + 0.2, b[1]], [b[0] - 0.2, b[1]]], style: st });
    }
    let g = scene.goal;
    shapes.push(Shape::Polyline { points: vec![g, [g[0], g[1] + 1.2]], style: GOAL, id: None });
    shapes.push(Shape::Polygon { points: vec![[g[0], g[1] + 1.2], [g[0] + 0.7, g[1] + 0.95], [g[0], g[1] + 0.7]], style: GOAL });
    shapes.push(Shape::Dot { at: g, r_px: 4.0, style: GOAL, id: Some("goal".into()) });
    shapes.push(Shape::Label { at: [g[0] + 0.8, g[1] + 1.0], text: "goal".into(), style: TEXT });
    let visible = |p: &[f64; 2]| p[1] <= top && p[0] >= x0 && p[0] <= x1;
    let flight: Vec<[f64; 2]> = scene.flight.iter().copied().filter(visible).collect();
    shapes.push(Shape::Polyline { points: flight, style: FLIGHT, id: Some("flight".into()) });
    shapes.push(Shape::Polyline { points: vec![scene.hit, g], style: MISS, id: None });
    shapes.push(Shape::Polyline { points: scene.arm.to_vec(), style: ARM, id: Some("arm".into()) });
    for (k, j) in scene.arm.iter().enumerate() {
        let id = (k == 3).then(|| "arm-tip".to_string());
        shapes.push(Shape::Dot { at: *j, r_px: if k == 3 { 4.0 } else { 3.0 }, style: JOINT, id });
    }
    shapes.push(Shape::Dot { at: scene.hit, r_px: 5.0, style: HIT, id: Some("hit".into()) });
    let note = match scene.landing {
        Landing::Ground => "hit",
        Landing::ReleasedBelowGround => "released below ground",
        Landing::LeftRange => "left the landscape",
        Landing::Timeout => "still flying after the time limit",
    };
    let hit_label = [scene.hit[0].clamp(x0 + 0.5, x1 - 3.0), (scene.hit[1] - 0.55).max(bottom + 0.1)];
    shapes.push(Shape::Label { at: hit_label, text: note.into(), style: TEXT });
    Figure {
        columns: 1,
        panels: vec![Panel {
            caption: format!("arm at release, flight and hit point (release speed {:.2} m/s)", scene.velocity[0].hypot(scene.velocity[1])),
            x: [x0, x1],
            y: [bottom, top],
            shapes,
        }],
    }
}

// ---------------------------------------------------------------------------------------------
// Grasp

/// Everything drawn of one grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspScene {
    pub grasp_type: GraspType,
    pub object: &'static prefhrl_grasp::ObjectSpec,
    /// Object centre and orientation (w, x, y, z) before the grasp and after the hold, world.
    pub object_before: ([f64; 3], [f64; 4]),
    pub object_after: ([f64; 3], [f64; 4]),
    /// The palm before the grasp (at the pre-grasp pose) and after the hold (lifted), world.
    pub palm_before: Isometry3<f64>,
    pub palm_after: Isometry3<f64>,
    /// The palm at the grasp pose, world (the end of the approach).
    pub palm_grasp: Isometry3<f64>,
    /// Finger joint angles (θ₁, θ₂) of thumb, index, middle: open preshape, closed.
    pub fingers_open: [[f64; 2]; 3],
    pub fingers_closed: [[f64; 2]; 3],
}

fn iso(p: [f64; 3], q: [f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])))
}

/// The grasp of executed ω (object frame) with option `option` (the grasp type), from the
/// physics' `GroundTruth::view` (s̃, object before and after, closed finger angles).
pub fn grasp_scene(params: &GraspParams, option: u32, omega: &[f64], view: &[f64; MAX_VIEW_DIM]) -> Result<GraspScene, DrawError> {
    let grasp_type = GraspType::from_index(option as usize).ok_or(DrawError::Option(option))?;
    if omega.len() < 10 {
        return Err(DrawError::OmegaLen { got: omega.len() as u32, need: 10 });
    }
    let v = GroundTruth::GRASP_VIEW;
    let id = view[v.scene];
    let object = (id >= 0.0 && id.fract() == 0.0).then(|| prefhrl_grasp::object(id as u32).ok()).flatten().ok_or(DrawError::Object(id))?;
    let pose = ObjectPose::new(view[v.scene + 1], view[v.scene + 2], view[v.scene + 3]);
    let nominal = object.isometry(&pose);
    let nominal_pose = {
        let q = nominal.rotation.quaternion();
        ([nominal.translation.x, nominal.translation.y, nominal.translation.z], [q.w, q.i, q.j, q.k])
    };
    // A rollout the simulator rejected leaves the poses zero: the object lay where it was.
    let read = |at: usize| {
        let q = [view[at + 3], view[at + 4], view[at + 5], view[at + 6]];
        if q.iter().map(|x| x * x).sum::<f64>() > 1e-12 { ([view[at], view[at + 1], view[at + 2]], q) } else { nominal_pose }
    };
    let mut w = [0.0; 10];
    w.copy_from_slice(&omega[..10]);
    let norm = w[6..].iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm > 1e-9 {
        for x in &mut w[6..] {
            *x /= norm;
        }
    } else {
        w[6..].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
    }
    let world = prefhrl_grasp::omega_object_to_world(object, &pose, &w);
    let q = [world[6], world[7], world[8], world[9]];
    let palm_grasp = iso([world[3], world[4], world[5]], q);
    let mut palm_after = palm_grasp;
    palm_after.translation.vector.z += params.lift_height;
    let motion = grasp_type.closing_motion();
    let mut fingers_closed = [[0.0; 2]; 3];
    for (f, c) in fingers_closed.iter_mut().enumerate() {
        *c = [view[v.fingers + 2 * f], view[v.fingers + 2 * f + 1]];
    }
    Ok(GraspScene {
        grasp_type,
        object,
        object_before: read(v.before),
        object_after: read(v.after),
        palm_before: iso([world[0], world[1], world[2]], q),
        palm_after,
        palm_grasp,
        fingers_open: motion.fingers.map(|f| f.open),
        fingers_closed,
    })
}

/// Points on the surface of an object (object frame) whose projections' convex hull is the
/// object's outline from any direction.
fn object_hull_points(shape: &ObjectShape) -> Vec<Vector3<f64>> {
    match *shape {
        ObjectShape::Cuboid { half_extents: h } => {
            let mut v = Vec::new();
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        v.push(Vector3::new(sx * h[0], sy * h[1], sz * h[2]));
                    }
                }
            }
            v
        }
        ObjectShape::Cylinder { radius, half_height } => (0..48)
            .flat_map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 48.0;
                [-half_height, half_height].map(|z| Vector3::new(radius * a.cos(), radius * a.sin(), z))
            })
            .collect(),
        ObjectShape::Sphere { radius } => (0..=12)
            .flat_map(|i| {
                let lat = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / 12.0;
                (0..24).map(move |k| {
                    let a = k as f64 * std::f64::consts::TAU / 24.0;
                    Vector3::new(radius * lat.cos() * a.cos(), radius * lat.cos() * a.sin(), radius * lat.sin())
                })
            })
            .collect(),
    }
}

fn box_points(lo: [f64; 3], hi: [f64; 3]) -> Vec<Vector3<f64>> {
    let mut v = Vec::with_capacity(8);
    for x in [lo[0], hi[0]] {
        for y in [lo[1], hi[1]] {
            for z in [lo[2], hi[2]] {
                v.push(Vector3::new(x, y, z));
            }
        }
    }
    v
}

/// Convex hull (Andrew's monotone chain), counter-clockwise.
pub fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let it: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in it {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// A view direction: which two world axes are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// From the side: world x right, z up.
    Side,
    /// From above: world x right, y up.
    Top,
}

impl View {
    fn project(self, p: &Point3<f64>) -> [f64; 2] {
        match self {
            View::Side => [p.x, p.z],
            View::Top => [p.x, p.y],
        }
    }
}

fn outline(view: View, t: &Isometry3<f64>, pts: &[Vector3<f64>]) -> Vec<[f64; 2]> {
    convex_hull(pts.iter().map(|v| view.project(&(t * Point3::from(*v)))).collect())
}

/// The hand's outlines (palm, then each finger link) at palm pose `palm` with finger angles.
pub fn hand_outlines(view: View, grasp_type: GraspType, palm: &Isometry3<f64>, angles: &[[f64; 2]; 3]) -> Vec<(Vec<[f64; 2]>, bool)> {
    let h = PALM_HALF_EXTENTS;
    let mut out = vec![(outline(view, palm, &box_points([-h[0], -h[1], -2.0 * h[2]], [h[0], h[1], 0.0])), true)];
    let motion = grasp_type.closing_motion();
    let (t, w) = (LINK_THICKNESS / 2.0, LINK_WIDTH / 2.0);
    for (i, a) in angles.iter().enumerate() {
        let links = finger_link_poses(&motion, i, *a);
        for (k, link) in links.iter().enumerate() {
            let len = if k == 0 { PROXIMAL_LENGTH } else { DISTAL_LENGTH };
            out.push((outline(view, &(palm * link), &box_points([-t, -w, 0.0], [t, w, len])), false));
        }
    }
    out
}

/// The figure of a grasp: before the grasp and after the hold (columns), from the side and
/// from above (rows).
pub fn grasp_figure(scene: &GraspScene) -> Figure {
    let c = scene.object_before.0;
    let half = 0.2;
    let body = object_hull_points(&scene.object.shape);
    let mut panels = Vec::new();
    for view in [View::Side, View::Top] {
        for after in [false, true] {
            let (x, y) = match view {
                View::Side => ([c[0] - half, c[0] + half], [-0.02, 0.36]),
                View::Top => ([c[0] - half, c[0] + half], [c[1] - 0.12, c[1] + 0.12]),
            };
            let mut shapes = Vec::new();
            if view == View::Side {
                shapes.push(Shape::Polygon { points: vec![[x[0], 0.0], [x[1], 0.0], [x[1], -0.04], [x[0], -0.04]], style: TABLE });
            } else {
                shapes.push(Shape::Polygon { points: vec![[x[0], y[0]], [x[1], y[0]], [x[1], y[1]], [x[0], y[1]]], style: TABLE });
            }
            let before_t = iso(scene.object_before.0, scene.object_before.1);
            if after {
                // Where the object lay, faintly, then where it is.
                shapes.push(Shape::Polygon { points: outline(view, &before_t, &body), style: OBJECT_BEFORE });
                shapes.push(Shape::Polygon { points: outline(view, &iso(scene.object_after.0, scene.object_after.1), &body), style: OBJECT });
            } else {
                shapes.push(Shape::Polygon { points: outline(view, &before_t, &body), style: OBJECT });
                // The approach: pre-grasp → grasp, palm centre.
                let a = view.project(&Point3::from(scene.palm_before.translation.vector));
                let b = view.project(&Point3::from(scene.palm_grasp.translation.vector));
                shapes.push(Shape::Polyline { points: vec![a, b], style: PATH, id: None });
            }
            let (palm, angles) = if after { (&scene.palm_after, &scene.fingers_closed) } else { (&scene.palm_before, &scene.fingers_open) };
            for (pts, is_palm) in hand_outlines(view, scene.grasp_type, palm, angles) {
                shapes.push(Shape::Polygon { points: pts, style: if is_palm { PALM } else { FINGER } });
            }
            if view == View::Top {
                // From above the hand hides the object: its outline on top.
                let now = if after { iso(scene.object_after.0, scene.object_after.1) } else { before_t };
                shapes.push(Shape::Polygon { points: outline(view, &now, &body), style: OBJECT_OUTLINE });
            }
            let caption = format!(
                "{} — {}",
                if after { "after the hold" } else { "before the grasp" },
                match view {
                    View::Side => "side (x–z)",
                    View::Top => "from above (x–y)",
                }
            );
            panels.push(Panel { caption, x, y, shapes });
        }
    }
    Figure { columns: 2, panels }
}

// ---------------------------------------------------------------------------------------------
// Rendering

fn fmt_points(panel: &Panel, w: f64, pts: &[[f64; 2]]) -> String {
    let mut s = String::new();
    for p in pts {
        let q = panel.to_px(w, *p);
        let _ = write!(s, "{:.2},{:.2} ", q[0], q[1]);
    }
    s
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The figure as one SVG document `width` pixels wide; `prefix` makes element ids unique on a
/// page with several figures (an element with id `I` gets `{prefix}-I`).
pub fn to_svg(fig: &Figure, width: f64, prefix: &str) -> String {
    let cols = fig.columns.max(1);
    let gap = 10.0;
    let caption_h = 18.0;
    let pw = (width - gap * (cols as f64 - 1.0)) / cols as f64;
    let rows: Vec<&[Panel]> = fig.panels.chunks(cols).collect();
    let row_h: Vec<f64> = rows.iter().map(|r| r.iter().map(|p| p.height_px(pw)).fold(0.0, f64::max) + caption_h).collect();
    let height = row_h.iter().sum::<f64>() + gap * (rows.len().saturating_sub(1)) as f64;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"sans-serif\">"
    );
    let mut y = 0.0;
    for (r, row) in rows.iter().enumerate() {
        for (c, panel) in row.iter().enumerate() {
            let x = c as f64 * (pw + gap);
            let ph = panel.height_px(pw);
            let _ = write!(s, "<g transform=\"translate({x:.2},{y:.2})\">");
            let _ = write!(s, "<text x=\"2\" y=\"13\" font-size=\"12\" fill=\"#333\">{}</text>", esc(&panel.caption));
            let _ = write!(
                s,
                "<svg x=\"0\" y=\"{caption_h}\" width=\"{pw:.2}\" height=\"{ph:.2}\" overflow=\"hidden\"><rect width=\"100%\" height=\"100%\" fill=\"#f4f8fc\" stroke=\"#ccd\"/>"
            );
            for shape in &panel.shapes {
                render_svg_shape(&mut s, panel, pw, shape, prefix);
            }
            s.push_str("</svg></g>");
        }
        y += row_h[r] + gap;
    }
    s.push_str("</svg>");
    s
}

fn paint(st: &Style, fill: bool) -> String {
    format!(
        "stroke=\"{}\" stroke-width=\"{}\" fill=\"{}\" opacity=\"{}\"{} stroke-linejoin=\"round\" stroke-linecap=\"round\"",
        st.stroke,
        st.width,
        if fill { st.fill } else { "none" },
        st.opacity,
        if st.dashed { " stroke-dasharray=\"6 4\"" } else { "" }
    )
}

fn id_attr(prefix: &str, id: &Option<String>) -> String {
    id.as_ref().map(|i| format!(" id=\"{prefix}-{i}\"")).unwrap_or_default()
}

fn render_svg_shape(s: &mut String, panel: &Panel, w: f64, shape: &Shape, prefix: &str) {
    match shape {
        Shape::Polyline { points, style, id } => {
            let _ = write!(s, "<polyline{} points=\"{}\" {}/>", id_attr(prefix, id), fmt_points(panel, w, points), paint(style, false));
        }
        Shape::Polygon { points, style } => {
            let _ = write!(s, "<polygon points=\"{}\" {}/>", fmt_points(panel, w, points), paint(style, true));
        }
        Shape::Dot { at, r_px, style, id } => {
            let p = panel.to_px(w, *at);
            let _ = write!(s, "<circle{} cx=\"{:.3}\" cy=\"{:.3}\" r=\"{r_px}\" {}/>", id_attr(prefix, id), p[0], p[1], paint(style, true));
        }
        Shape::Label { at, text, style } => {
            let p = panel.to_px(w, *at);
            let _ = write!(s, "<text x=\"{:.2}\" y=\"{:.2}\" font-size=\"12\" fill=\"{}\">{}</text>", p[0], p[1], style.fill, esc(text));
        }
    }
}

/// The figure as text: each panel a grid of `width` × (proportional) characters, panels side
/// by side per row. Drawing order as in SVG: later shapes overwrite earlier ones.
pub fn to_text(fig: &Figure, width: usize) -> String {
    let cols = fig.columns.max(1);
    let pw = ((width + 2) / cols).saturating_sub(2).max(10);
    let mut out = String::new();
    for row in fig.panels.chunks(cols) {
        let grids: Vec<Vec<Vec<char>>> = row.iter().map(|p| text_panel(p, pw)).collect();
        let h = grids.iter().map(Vec::len).max().unwrap_or(0);
        let captions: Vec<String> = row.iter().map(|p| p.caption.chars().take(pw).collect()).collect();
        for (k, c) in captions.iter().enumerate() {
            let _ = write!(out, "{c:<pw$}{}", if k + 1 < captions.len() { "  " } else { "\n" });
        }
        for y in 0..h {
            for (k, g) in grids.iter().enumerate() {
                let line: String = g.get(y).map(|l| l.iter().collect()).unwrap_or_else(|| " ".repeat(pw));
                out.push_str(&line);
                out.push_str(if k + 1 < grids.len() { "  " } else { "" });
            }
            out.push('\n');
        }
    }
    out
}

fn text_panel(panel: &Panel, w: usize) -> Vec<Vec<char>> {
    // A character cell is about twice as tall as wide.
    let h = ((w as f64) * (panel.y[1] - panel.y[0]) / (panel.x[1] - panel.x[0]) / 2.0).round().max(3.0) as usize;
    let mut g = vec![vec![' '; w]; h];
    let cell = |p: [f64; 2]| -> (f64, f64) {
        ((p[0] - panel.x[0]) / (panel.x[1] - panel.x[0]) * w as f64, (panel.y[1] - p[1]) / (panel.y[1] - panel.y[0]) * h as f64)
    };
    let put = |g: &mut Vec<Vec<char>>, cx: f64, cy: f64, ch: char| {
        if cx >= 0.0 && cy >= 0.0 && (cx as usize) < w && (cy as usize) < h {
            g[cy as usize][cx as usize] = ch;
        }
    };
    for shape in &panel.shapes {
        match shape {
            Shape::Polygon { points, style } if points.len() >= 3 => {
                if style.glyph == '_' {
                    continue; // the table's fill would hide everything from above
                }
                for (y, row) in g.iter_mut().enumerate() {
                    for (x, c) in row.iter_mut().enumerate() {
                        let wx = panel.x[0] + (x as f64 + 0.5) / w as f64 * (panel.x[1] - panel.x[0]);
                        let wy = panel.y[1] - (y as f64 + 0.5) / h as f64 * (panel.y[1] - panel.y[0]);
                        if inside(points, [wx, wy]) {
                            *c = style.glyph;
                        }
                    }
                }
            }
            Shape::Polyline { points, style, .. } => {
                for seg in points.windows(2) {
                    let (a, b) = (cell(seg[0]), cell(seg[1]));
                    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) * 2.0).ceil().max(1.0) as usize;
                    for k in 0..=n {
                        let t = k as f64 / n as f64;
                        put(&mut g, a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, style.glyph);
                    }
                }
            }
            Shape::Dot { at, style, .. } => {
                let (x, y) = cell(*at);
                put(&mut g, x, y, style.glyph);
            }
            Shape::Label { at, text, .. } => {
                let (x, y) = cell(*at);
                for (k, ch) in text.chars().enumerate() {
                    put(&mut g, x + k as f64, y, ch);
                }
            }
            _ => {}
        }
    }
    g
}

/// Whether `p` is inside the polygon (even–odd rule).
fn inside(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut c = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
            c = !c;
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The (cx, cy) of the circle with the given id in an SVG document.
    fn circle_at(svg: &str, id: &str) -> [f64; 2] {
        let start = svg.find(&format!("id=\"{id}\"")).unwrap_or_else(|| panic!("no element {id}"));
        let rest = &svg[start..];
        let attr = |name: &str| -> f64 {
            let k = rest.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
            rest[k..k + rest[k..].find('"').unwrap()].parse().unwrap()
        };
        [attr("cx"), attr("cy")]
    }

    /// Pixel → world, the inverse of [`Panel::to_px`].
    fn to_world(panel: &Panel, w: f64, p: [f64; 2]) -> [f64; 2] {
        let s = w / (panel.x[1] - panel.x[0]);
        [p[0] / s + panel.x[0], panel.y[1] - p[1] / s]
    }

    #[test]
    fn the_drawn_hit_point_is_the_physics_hit_point_and_the_arm_tip_the_forward_kinematics() {
        let params = BallParams::default();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(7);
        for (option, omega, s) in [(0u32, [0.9, -0.4, -0.3, 2.0, 1.5, 1.0], 4.0), (1, [2.3, 0.3, 0.2, -1.0, -1.2, -0.8], 12.5)] {
            let opt = BallOption::from_index(option as usize).unwrap();
            // What the physics computed, with its execution noise.
            let thrown = prefhrl_ball::throw_noisy(&params, opt, &omega, s, &mut rng).unwrap();
            let scene = ball_scene(&params, option, &thrown.executed_omega, s).unwrap();
            let fig = ball_figure(&params, &scene);
            let svg = to_svg(&fig, 900.0, "A");
            // The panel sits below a caption of 18 px.
            let panel = &fig.panels[0];
            let hit_px = circle_at(&svg, "A-hit");
            let hit = to_world(panel, 900.0, [hit_px[0], hit_px[1]]);
            for k in 0..2 {
                assert!((hit[k] - thrown.throw.hit[k]).abs() < 1e-2, "hit {hit:?} vs {:?}", thrown.throw.hit);
            }
            assert_eq!(scene.hit, thrown.throw.hit);
            let q = [thrown.executed_omega[0], thrown.executed_omega[1], thrown.executed_omega[2]];
            let tip = prefhrl_ball::forward_kinematics(&params, opt, &q);
            let tip_px = circle_at(&svg, "A-arm-tip");
            let drawn = to_world(panel, 900.0, tip_px);
            for k in 0..2 {
                assert!((drawn[k] - tip[k]).abs() < 1e-2, "tip {drawn:?} vs {tip:?}");
                assert!((scene.arm[3][k] - tip[k]).abs() < 1e-12);
            }
            assert_eq!(scene.arm[0], params.base(opt), "the arm starts at the option's base");
            // The flight starts at the release point and ends at the hit point.
            assert_eq!(scene.flight[0], scene.release);
            let last = scene.flight[scene.flight.len() - 1];
            assert!((last[0] - scene.hit[0]).abs() < 1e-6 && (last[1] - scene.hit[1]).abs() < 1e-6, "{last:?} vs {:?}", scene.hit);
        }
    }

    #[test]
    fn bad_rollouts_are_refused_with_the_reason() {
        let params = BallParams::default();
        assert_eq!(ball_scene(&params, 5, &[0.0; 6], 1.0).unwrap_err(), DrawError::Option(5));
        assert!(matches!(ball_scene(&params, 0, &[0.0; 3], 1.0), Err(DrawError::OmegaLen { got: 3, need: 6 })));
        let mut view = [0.0; MAX_VIEW_DIM];
        view[0] = 42.0;
        assert_eq!(grasp_scene(&GraspParams::default(), 0, &[0.0; 10], &view).unwrap_err(), DrawError::Object(42.0));
    }

    #[test]
    fn the_drawn_grasp_follows_the_simulator() {
        let params = GraspParams::default();
        let d = &prefhrl_grasp::demonstrations(GraspType::Power)[0];
        let r = prefhrl_grasp::rollout(&params, d.object_id, &d.pose, d.grasp_type, &d.omega).unwrap();
        assert!(r.lifted, "the demonstration lifts");
        let mut view = [0.0; MAX_VIEW_DIM];
        let v = GroundTruth::GRASP_VIEW;
        view[..4].copy_from_slice(&[d.object_id as f64, d.pose.x, d.pose.y, d.pose.yaw]);
        for (at, (p, q)) in [(v.before, r.object_before), (v.after, r.object_after)] {
            view[at..at + 3].copy_from_slice(&p);
            view[at + 3..at + 7].copy_from_slice(&q);
        }
        for f in 0..3 {
            view[v.fingers + 2 * f..v.fingers + 2 * f + 2].copy_from_slice(&r.closed_angles[f]);
        }
        let scene = grasp_scene(&params, d.grasp_type.index() as u32, &r.executed_omega, &view).unwrap();
        let fig = grasp_figure(&scene);
        assert_eq!(fig.panels.len(), 4);
        // The object is drawn where the simulator left it: the side view's outline of the
        // object after the hold is lifted by the object's measured Δp_z.
        let top_of = |poly: &[[f64; 2]]| poly.iter().map(|p| p[1]).fold(f64::MIN, f64::max);
        let polys = |panel: &Panel| -> Vec<Vec<[f64; 2]>> {
            panel.shapes.iter().filter_map(|s| if let Shape::Polygon { points, style } = s { (style.glyph == '@').then(|| points.clone()) } else { None }).collect()
        };
        let before = polys(&fig.panels[0]);
        let after = polys(&fig.panels[1]);
        assert_eq!((before.len(), after.len()), (1, 1));
        let lift = top_of(&after[0]) - top_of(&before[0]);
        assert!(lift > 0.1, "a lifted object is drawn higher: {lift}");
        assert!((r.object_after.0[2] - r.object_before.0[2] - r.outcome[1]).abs() < 1e-9);
        // The hand after the hold is the grasp pose lifted by lift_height.
        assert!((scene.palm_after.translation.z - scene.palm_grasp.translation.z - params.lift_height).abs() < 1e-12);
        // Text rendering draws the object and the hand.
        let text = to_text(&fig, 80);
        assert!(text.contains('@') && text.contains('H'), "{text}");
    }

    #[test]
    fn hull_of_a_square_with_an_inner_point() {
        let h = convex_hull(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]);
        assert_eq!(h.len(), 4);
        assert!(inside(&h, [0.5, 0.5]) && !inside(&h, [1.5, 0.5]));
    }
}
