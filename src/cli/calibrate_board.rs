//! `calibrate pose`, `calibrate table --board` and `calibrate grab`: a
//! chessboard laid on the table, found automatically, and frames captured
//! from the camera to find it in.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use toml_edit::{value, Array};

use super::calibration_doc::{read_doc, section, write_doc};
use tetherlab::vision::calibrate::expand_images;
use tetherlab::vision::pose::{find_board, find_board_in, fit_pose, BoardPlacement, BoardView};
use tetherlab::vision::Calibration;

/// The board and where it lies on the table.
#[derive(Debug, Clone, Args)]
pub struct BoardArgs {
    /// Inner corners, columns x rows, e.g. 9x6.
    #[arg(long)]
    pub chessboard: String,
    /// Square size [mm].
    #[arg(long)]
    pub square_mm: f64,
    /// Where the board lies on the table: its first inner corner (the one
    /// OpenCV numbers 0) at `X,Y` [m], optionally with the angle of its rows
    /// from a1 (shaft toward reel) `X,Y,DEG`.
    #[arg(long)]
    pub board_at: String,
}

/// `calibrate pose`.
#[derive(Debug, Args)]
pub struct PoseArgs {
    /// Images of the board, one per table angle: a glob, in name order.
    #[arg(long)]
    images: String,
    /// The main shaft's angle of each image [deg], in the images' order, e.g. `0,60,120,180,240,300`.
    #[arg(long)]
    shaft_deg: String,
    #[command(flatten)]
    board: BoardArgs,
    /// The table's inclination [deg].
    #[arg(long, default_value_t = 12.0)]
    inclination_deg: f64,
    /// Calibration file to update: its intrinsics are used; it becomes `mounting = "fixed"` with `[fixed]`.
    #[arg(long)]
    calibration: PathBuf,
}

/// `calibrate grab`.
#[derive(Debug, Args)]
pub struct GrabArgs {
    /// The camera: an OpenCV index (0) or a path / URL (a video file plays as a camera).
    #[arg(long, default_value = "0")]
    device: String,
    /// Frames to save.
    #[arg(long, default_value_t = 1)]
    count: u32,
    /// Seconds between saved frames (turn the table or move the board meanwhile).
    #[arg(long, default_value_t = 0.0)]
    every_s: f64,
    /// Report, per frame, whether this chessboard (inner corners `CxR`) is in it.
    #[arg(long)]
    chessboard: Option<String>,
    /// Directory for `grab_NNN.png`.
    #[arg(long)]
    out: PathBuf,
}

/// `9x6` as (columns, rows).
pub fn parse_board(text: &str) -> anyhow::Result<(i32, i32)> {
    text.split_once('x')
        .and_then(|(a, b)| Some((a.parse::<i32>().ok()?, b.parse::<i32>().ok()?)))
        .filter(|&(a, b)| a >= 2 && b >= 2)
        .with_context(|| format!("--chessboard: expected inner corners like 9x6, got `{text}`"))
}

impl BoardArgs {
    /// The placement these arguments describe.
    pub fn placement(&self) -> anyhow::Result<BoardPlacement> {
        if !(self.square_mm > 0.0 && self.square_mm.is_finite()) {
            bail!("--square-mm must be > 0, got {}", self.square_mm);
        }
        let v: Vec<f64> = self
            .board_at
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .ok()
            .filter(|v: &Vec<f64>| (2..=3).contains(&v.len()) && v.iter().all(|x| x.is_finite()))
            .with_context(|| {
                format!(
                    "--board-at: expected X,Y or X,Y,DEG (metres, degrees), got `{}`",
                    self.board_at
                )
            })?;
        Ok(BoardPlacement {
            corners: parse_board(&self.chessboard)?,
            square_m: self.square_mm * 1e-3,
            origin_m: [v[0], v[1]],
            angle_rad: v.get(2).copied().unwrap_or(0.0).to_radians(),
        })
    }
}

/// Correspondences `(u_px, v_px, x_m, y_m)` of a board image, for the table homography.
pub fn board_points(image: &Path, board: &BoardArgs) -> anyhow::Result<Vec<[f64; 4]>> {
    let placement = board.placement()?;
    let corners = find_board(image, placement.corners)?.with_context(|| {
        format!(
            "{}: chessboard {} not found (check --chessboard: inner corners, columns x rows)",
            image.display(),
            board.chessboard
        )
    })?;
    println!("{}: chessboard {} found", image.display(), board.chessboard);
    Ok(corners
        .iter()
        .zip(placement.corners_m())
        .map(|(p, m)| [p[0], p[1], m[0], m[1]])
        .collect())
}

/// `calibrate pose`.
pub fn pose(a: PoseArgs) -> anyhow::Result<()> {
    let placement = a.board.placement()?;
    let paths = expand_images(&a.images)?;
    let angles: Vec<f64> = a
        .shaft_deg
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--shaft-deg: expected degrees like 0,60,120, got `{}`", a.shaft_deg))?;
    if angles.len() != paths.len() {
        bail!(
            "--shaft-deg gives {} angles for {} images ({}): one per image, in name order",
            angles.len(),
            paths.len(),
            a.images
        );
    }
    let mut doc = read_doc(&a.calibration)?;
    let cal = Calibration::from_toml_str(&doc.to_string(), &a.calibration.display().to_string())?;
    let mut views = Vec::new();
    for (k, (p, deg)) in paths.iter().zip(&angles).enumerate() {
        match find_board(p, placement.corners)? {
            Some(c) => {
                eprintln!(
                    "image {}/{} {} (shaft {deg}°): board found",
                    k + 1,
                    paths.len(),
                    p.display()
                );
                views.push(BoardView {
                    corners_px: c,
                    shaft_rad: deg.to_radians(),
                });
            }
            None => eprintln!(
                "image {}/{} {} (shaft {deg}°): board not found; image not used",
                k + 1,
                paths.len(),
                p.display()
            ),
        }
    }
    let fit = fit_pose(&cal, &placement, &views, a.inclination_deg)?;
    if fit.rms_px > 1.0 {
        eprintln!(
            "warning: RMS reprojection error {:.2} px: check --board-at, --shaft-deg and --inclination-deg",
            fit.rms_px
        );
    }
    section(&mut doc, "camera").insert("mounting", value("fixed"));
    section(&mut doc, "table").remove("pixel_to_table");
    let fixed = section(&mut doc, "fixed");
    fixed.insert("rvec", value(Array::from_iter(fit.pose.rvec)));
    fixed.insert("tvec_m", value(Array::from_iter(fit.pose.tvec_m)));
    fixed.insert("inclination_deg", value(fit.pose.inclination_deg));
    fixed.insert("psi0_deg", value(0.0));
    // The result must load before it replaces the file.
    Calibration::from_toml_str(&doc.to_string(), &a.calibration.display().to_string())?;
    write_doc(&a.calibration, &doc)?;
    println!(
        "pose from {} views: RMS reprojection error {:.3} px (worst corner {:.3} px); shaft point {:.3} m from the camera; wrote [fixed] to {}",
        views.len(),
        fit.rms_px,
        fit.max_px,
        nalgebra::Vector3::from(fit.pose.tvec_m).norm(),
        a.calibration.display()
    );
    Ok(())
}

/// `calibrate grab`.
pub fn grab(a: GrabArgs) -> anyhow::Result<()> {
    let board = a.chessboard.as_deref().map(parse_board).transpose()?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut cap = match a.device.parse::<i32>() {
        Ok(i) => VideoCapture::new(i, videoio::CAP_ANY)?,
        Err(_) => VideoCapture::from_file(&a.device, videoio::CAP_ANY)?,
    };
    if !cap.is_opened()? {
        bail!("cannot open camera {}", a.device);
    }
    let mut frame = Mat::default();
    let grabbing = tetherlab::clock::Stopwatch::start();
    let every = std::time::Duration::from_secs_f64(a.every_s.max(0.0));
    for k in 0..a.count {
        std::thread::sleep(grabbing.left(every * k));
        if !cap.read(&mut frame)? || frame.empty() {
            bail!("camera {} gave no frame {} of {}", a.device, k + 1, a.count);
        }
        let path = a.out.join(format!("grab_{k:03}.png"));
        if !imgcodecs::imwrite_def(path.display().to_string(), &frame)? {
            bail!("cannot write {}", path.display());
        }
        let found = match board {
            Some(b) => {
                let mut gray = Mat::default();
                opencv::imgproc::cvt_color_def(&frame, &mut gray, opencv::imgproc::COLOR_BGR2GRAY)?;
                if find_board_in(&gray, b)?.is_some() {
                    "; board found"
                } else {
                    "; board NOT found"
                }
            }
            None => "",
        };
        println!("{} ({}x{} px){found}", path.display(), frame.cols(), frame.rows());
    }
    Ok(())
}
