//! The run directory's CSV files (the README's table of them says what each
//! one is for).

use serde::Serialize;

use super::finite;
use crate::vision::replay::Row;
use crate::vision::source::FrameTruth;
use crate::vision::track::Observation;

/// One `telemetry.csv` row: an MCU sample on the run's time axis.
#[derive(Debug, Default, Serialize)]
pub struct TelemetryRow {
    /// Arrival [s of host time].
    pub host_s: f64,
    /// MCU clock of the sample [ticks].
    pub mcu_clock: u64,
    /// Run time [s from the transit start].
    pub t_s: f64,
    /// Reel position [steps].
    pub reel_steps: i32,
    /// Main-shaft position [steps].
    pub shaft_steps: i32,
    /// Slider position [steps].
    pub slider_steps: i32,
    /// L1 of the reel's position [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// Table angle of the shaft's position [rad].
    pub shaft_rad: f64,
    /// Reel segments queued.
    pub reel_queue: u16,
    /// Main-shaft segments queued.
    pub shaft_queue: u16,
    /// Fault flag bits.
    pub faults: u8,
    /// 1 while the clamp holds the subsatellite.
    pub clamp_hold: u8,
}

/// One `truth.csv` row: what a simulated camera's frame showed, in truth.
/// One layout for the dry-run's truth and a synthetic recording's (the
/// simulator's, and `tests/data/gen_synthetic_video.py`'s).
#[derive(Debug, Default, Serialize)]
pub struct TruthRow {
    /// Frame number.
    pub frame: u64,
    /// Frame time [s] (a dry-run: run time; a recording: its own time).
    pub t_s: f64,
    /// True L1 [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// True th1 [rad].
    pub theta1_rad: f64,
    /// True th2 [rad].
    pub theta2_rad: f64,
    /// Climber on the table [m, table frame].
    pub climber_x_m: f64,
    /// Climber [m].
    pub climber_y_m: f64,
    /// Subsatellite [m].
    pub sub_x_m: f64,
    /// Subsatellite [m].
    pub sub_y_m: f64,
    /// 1 when the climber was in view (not occluded).
    pub climber_visible: u8,
    /// 1 when the subsatellite was in view.
    pub sub_visible: u8,
    /// 1 when the frame was recorded (0: dropped by the camera).
    pub recorded: u8,
}

impl TruthRow {
    /// The row of frame `frame` at `t_s` showing `truth`.
    pub fn of(frame: u64, t_s: f64, truth: &FrameTruth, recorded: bool) -> Self {
        Self {
            frame,
            t_s,
            l1_m: truth.l1_m,
            theta1_rad: truth.theta_rad[0],
            theta2_rad: truth.theta_rad[1],
            climber_x_m: truth.climber_m[0],
            climber_y_m: truth.climber_m[1],
            sub_x_m: truth.sub_m[0],
            sub_y_m: truth.sub_m[1],
            climber_visible: u8::from(truth.visible[0]),
            sub_visible: u8::from(truth.visible[1]),
            recorded: u8::from(recorded),
        }
    }
}

/// One `frame_times.csv` row: a recorded frame's number and time.
#[derive(Debug, Default, Serialize)]
pub struct FrameTimeRow {
    /// Frame number (a gap means dropped frames).
    pub frame: u64,
    /// Its time [s] (a run: run time).
    pub t_s: f64,
}

/// One `tracking.csv` row: a frame's markers and angles, empty cells where
/// unknown (a lost marker, a fixed camera's marker without a table angle,
/// angles not yet filtered).
#[derive(Debug, Default, Serialize)]
pub struct TrackingRow {
    /// Frame time [s].
    pub t_s: f64,
    /// Frame number.
    pub frame: u64,
    /// 1 when the climber was found.
    pub climber_found: u8,
    /// Its centroid in the image [px].
    pub climber_u_px: Option<f64>,
    /// [px].
    pub climber_v_px: Option<f64>,
    /// On the table [m].
    pub climber_x_m: Option<f64>,
    /// [m].
    pub climber_y_m: Option<f64>,
    /// 1 when the subsatellite was found.
    pub sub_found: u8,
    /// [px].
    pub sub_u_px: Option<f64>,
    /// [px].
    pub sub_v_px: Option<f64>,
    /// [m].
    pub sub_x_m: Option<f64>,
    /// [m].
    pub sub_y_m: Option<f64>,
    /// Raw th1 [rad].
    pub theta1_raw_rad: Option<f64>,
    /// Raw th2 [rad].
    pub theta2_raw_rad: Option<f64>,
    /// Zero-phase filtered th1 [rad].
    pub theta1_rad: Option<f64>,
    /// Filtered th2 [rad].
    pub theta2_rad: Option<f64>,
}

impl From<&Row> for TrackingRow {
    fn from(r: &Row) -> Self {
        let t = &r.track;
        let [c, s] = [t.climber, t.sub];
        let cell = |o: Option<Observation>, f: fn(&Observation) -> f64| finite(o.as_ref().map(f));
        Self {
            t_s: t.t_s,
            frame: t.frame,
            climber_found: u8::from(c.is_some()),
            climber_u_px: cell(c, |o| o.u_px),
            climber_v_px: cell(c, |o| o.v_px),
            climber_x_m: cell(c, |o| o.x_m),
            climber_y_m: cell(c, |o| o.y_m),
            sub_found: u8::from(s.is_some()),
            sub_u_px: cell(s, |o| o.u_px),
            sub_v_px: cell(s, |o| o.v_px),
            sub_x_m: cell(s, |o| o.x_m),
            sub_y_m: cell(s, |o| o.y_m),
            theta1_raw_rad: r.raw[0],
            theta2_raw_rad: r.raw[1],
            theta1_rad: r.filtered[0],
            theta2_rad: r.filtered[1],
        }
    }
}

/// One `commanded.csv` row: the planned motion at a run time.
#[derive(Debug, Default, Serialize)]
pub struct CommandedRow {
    /// Run time [s], to 0.1 ms.
    pub t_s: f64,
    /// Commanded L1 [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// Commanded L1dot [m/s] (0 outside the transit).
    #[serde(rename = "L1dot_mps")]
    pub l1dot_mps: f64,
    /// The reel's position for it [steps, fractional].
    pub reel_steps: f64,
    /// Table angle [rad].
    pub shaft_rad: f64,
    /// Table rate [rad/s].
    pub shaft_radps: f64,
}

/// One `motion.csv` row: a motion command as it went to the MCU, or an MCU
/// report that changes what runs (`daemon::motion_record`; the README says
/// how to replay them into every step's clock and position).
#[derive(Debug, Default, Clone, Copy, Serialize)]
pub struct MotionRow {
    /// When it was sent or arrived [s of host time].
    pub host_s: f64,
    /// `origin`, `scale`, `position`, `reset_step_clock`, `segment`, `replace_after`,
    /// `replaced`, `halt`, `home`, `homed`, `emergency_stop`, `shutdown` or
    /// `refused`.
    pub event: &'static str,
    /// `reel`, `main_shaft` or `slider` (empty: every axis, or none).
    pub axis: Option<&'static str>,
    /// MCU clock [ticks]: the step clock set, the cut, the last step kept, the
    /// homing's end, the shutdown, the sample; for `origin`, run time 0.
    pub clock: Option<u64>,
    /// A segment's direction: `forward` (position increases) or `backward`.
    pub dir: Option<&'static str>,
    /// Ticks from the step clock to the segment's first step.
    pub interval: Option<u32>,
    /// Steps in the segment.
    pub count: Option<u16>,
    /// Change of the interval from one step to the next [ticks].
    pub add: Option<i32>,
    /// Position [steps]: after the last step kept (`replaced`), 0 after a
    /// homing that found its switch, a telemetry sample's (`position`).
    pub position: Option<i32>,
    /// The MCU clock's rate [Hz] (`origin`).
    pub clock_hz: Option<u32>,
    /// An axis's steps per metre, or per radian for the main shaft (`scale`).
    pub steps_per_unit: Option<f64>,
    /// Its value at position 0 [m, or rad] (`scale`): L1 for the reel.
    pub value_at_zero: Option<f64>,
    /// The refused command's name (`refused`).
    pub detail: Option<&'static str>,
}

impl MotionRow {
    /// A row of `event` for `axis` at MCU `clock`, the rest empty.
    pub fn at(
        host_s: f64,
        event: &'static str,
        axis: Option<firmware_protocol::message::Axis>,
        clock: Option<u64>,
    ) -> Self {
        use firmware_protocol::message::Axis;
        Self {
            host_s,
            event,
            axis: axis.map(|a| match a {
                Axis::Reel => "reel",
                Axis::MainShaft => "main_shaft",
                Axis::Slider => "slider",
            }),
            clock,
            ..Self::default()
        }
    }

    /// A direction's name in the file.
    pub fn dir_name(d: firmware_protocol::message::Direction) -> &'static str {
        match d {
            firmware_protocol::message::Direction::Forward => "forward",
            firmware_protocol::message::Direction::Backward => "backward",
        }
    }
}
