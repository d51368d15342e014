//! `tetherlab calibrate intrinsics|table|colors`: write calibration files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use toml_edit::{value, Array, DocumentMut, Item, Table};

use super::calibrate_board::{parse_board, BoardArgs};
use super::calibration_doc::{read_doc, section, write_doc};

use tetherlab::vision::calibrate::{expand_images, intrinsics, suggest_colors, table_homography, Intrinsics};
use tetherlab::vision::Calibration;

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, Subcommand)]
enum What {
    /// Camera intrinsics from chessboard images (OpenCV calibrateCamera); writes `[camera]`.
    Intrinsics {
        /// Image glob, e.g. 'dir/*.png'.
        #[arg(long)]
        images: String,
        /// Inner corners, columns x rows, e.g. 9x6.
        #[arg(long)]
        chessboard: String,
        /// Square size [mm].
        #[arg(long)]
        square_mm: f64,
        /// Calibration file to create or update.
        #[arg(long)]
        calibration: PathBuf,
    },
    /// Pixel-to-table homography (a co-rotating camera) from a chessboard
    /// laid on the table (`--board`, found automatically) or from hand-picked
    /// `u_px,v_px,x_m,y_m` correspondences (`--points`); writes `table.pixel_to_table`.
    Table {
        /// Correspondences CSV (the fallback to --board).
        #[arg(long, conflicts_with = "board", required_unless_present = "board")]
        points: Option<PathBuf>,
        /// An image of a chessboard lying on the table; needs --chessboard, --square-mm, --board-at.
        #[arg(long, requires_all = ["chessboard", "square_mm", "board_at"])]
        board: Option<PathBuf>,
        /// Inner corners of --board, columns x rows.
        #[arg(long)]
        chessboard: Option<String>,
        /// Square size of --board [mm].
        #[arg(long)]
        square_mm: Option<f64>,
        /// Where --board lies: its first inner corner `X,Y` [m] on the table, optionally `X,Y,DEG`.
        #[arg(long)]
        board_at: Option<String>,
        /// Calibration file to update (its intrinsics undistort the pixels first).
        #[arg(long)]
        calibration: PathBuf,
        /// The reel's position on the table `X,Y` [m], in the points' frame
        /// (required if the file has no `table.reel_m` yet).
        #[arg(long)]
        reel_m: Option<String>,
    },
    /// A fixed camera's pose from a chessboard lying on the table, seen at
    /// several table angles; writes `[fixed]` (model: calibration/README.md).
    Pose(super::calibrate_board::PoseArgs),
    /// Capture frames from the camera into PNG files (for intrinsics, table and pose).
    Grab(super::calibrate_board::GrabArgs),
    /// Suggest HSV ranges from the red markers of a frame; with --calibration, write `[markers]`.
    Colors {
        /// A frame (PNG, JPEG).
        #[arg(long)]
        frame: PathBuf,
        /// Calibration file to update.
        #[arg(long)]
        calibration: Option<PathBuf>,
    },
}

/// Runs the chosen calibration: one function per subcommand, each reading
/// its inputs, fitting, then rewriting only its part of the calibration file.
pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    match args.what {
        What::Intrinsics {
            images,
            chessboard,
            square_mm,
            calibration,
        } => run_intrinsics(&images, &chessboard, square_mm, &calibration),
        What::Pose(a) => super::calibrate_board::pose(a),
        What::Grab(a) => super::calibrate_board::grab(a),
        What::Table {
            points,
            board,
            chessboard,
            square_mm,
            board_at,
            calibration,
            reel_m,
        } => {
            // Unwrapping the board's settings is free of effects: clap has
            // already made them required with --board.
            let board = board.map(|image| {
                let args = BoardArgs {
                    chessboard: chessboard.unwrap_or_default(),
                    square_mm: square_mm.unwrap_or_default(),
                    board_at: board_at.unwrap_or_default(),
                };
                (image, args)
            });
            run_table(points, board, &calibration, reel_m.as_deref())
        }
        What::Colors { frame, calibration } => run_colors(&frame, calibration.as_deref()),
    }
}

/// `calibrate intrinsics`: calibrateCamera over the images of a chessboard
/// of `square_mm` [mm] squares; writes `[camera]` (size, fx, fy, cx, cy, dist).
fn run_intrinsics(images: &str, chessboard: &str, square_mm: f64, calibration: &Path) -> anyhow::Result<()> {
    let (cols, rows) = parse_board(chessboard)?;
    if !(square_mm > 0.0 && square_mm.is_finite()) {
        bail!("--square-mm must be > 0, got {square_mm}");
    }
    let paths = expand_images(images)?;
    let n = paths.len();
    let r = intrinsics(&paths, (cols, rows), square_mm * 1e-3, &mut |k, p, found| {
        let what = if found {
            "board found"
        } else {
            "board not found; image not used"
        };
        eprintln!("image {}/{n} {}: chessboard {chessboard} {what}", k + 1, p.display());
    })?;
    for w in r.warnings() {
        eprintln!("warning: {w}");
    }
    let mut doc = read_doc(calibration)?;
    write_camera(section(&mut doc, "camera"), &r, calibration);
    write_doc(calibration, &doc)?;
    println!(
        "RMS reprojection error {:.4} px from {} images; fx {:.2} fy {:.2} cx {:.2} cy {:.2}; wrote [camera] to {}",
        r.rms_px,
        r.used.len(),
        r.fx,
        r.fy,
        r.cx,
        r.cy,
        calibration.display()
    );
    Ok(())
}

/// Puts the fitted intrinsics into `[camera]`, warning first if the file was
/// made for another image size (its homography and colours then no longer fit).
/// A file without a `mounting` gets `co-rotating`; an existing one is kept.
fn write_camera(camera: &mut Table, r: &Intrinsics, calibration: &Path) {
    let before = (
        camera.get("width_px").and_then(Item::as_integer),
        camera.get("height_px").and_then(Item::as_integer),
    );
    let size = (i64::from(r.size.0), i64::from(r.size.1));
    if let (Some(w), Some(h)) = before {
        if (w, h) != size {
            eprintln!(
                "warning: {} was for {w}x{h} px images and these are {}x{} px: its table homography and colours were made for the other size; calibrate them again",
                calibration.display(),
                size.0,
                size.1
            );
        }
    }
    if !camera.contains_key("mounting") {
        camera.insert("mounting", value("co-rotating"));
    }
    camera.insert("width_px", value(size.0));
    camera.insert("height_px", value(size.1));
    for (k, v) in [("fx", r.fx), ("fy", r.fy), ("cx", r.cx), ("cy", r.cy)] {
        camera.insert(k, value(v));
    }
    camera.insert("dist", value(Array::from_iter(r.dist)));
}

/// `calibrate table`: the pixel-to-table homography from `--points` or from
/// a chessboard image (`board`: the image and its settings); writes
/// `table.reel_m` (from `reel_m`, `X,Y` [m]) and `table.pixel_to_table`.
fn run_table(
    points: Option<PathBuf>,
    board: Option<(PathBuf, BoardArgs)>,
    calibration: &Path,
    reel_m: Option<&str>,
) -> anyhow::Result<()> {
    let mut doc = read_doc(calibration)?;
    let (pts, points) = match (points, board) {
        (Some(p), _) => (read_points(&p)?, p),
        (None, Some((image, args))) => (super::calibrate_board::board_points(&image, &args)?, image),
        (None, None) => bail!("give --board IMAGE (a chessboard on the table) or --points CSV"),
    };
    set_reel(section(&mut doc, "table"), reel_m, calibration)?;
    let cal = provisional_calibration(&doc, calibration)?;
    check_pixels_inside(&cal, &pts, &points, calibration)?;
    let (h, residuals) = table_homography(&cal, &pts)?;
    for (k, r) in residuals.iter().enumerate() {
        println!("point {} ({}:{}): residual {r:.3} mm", k + 1, points.display(), k + 2);
    }
    section(&mut doc, "table").insert("pixel_to_table", matrix(h));
    write_doc(calibration, &doc)?;
    println!("wrote table.pixel_to_table to {}", calibration.display());
    Ok(())
}

/// Sets `table.reel_m` from `--reel-m X,Y` [m]; without it the file must have one already.
fn set_reel(table: &mut Table, reel_m: Option<&str>, calibration: &Path) -> anyhow::Result<()> {
    if let Some(text) = reel_m {
        let (x, y) = text
            .split_once(',')
            .and_then(|(a, b)| Some((a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?)))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .with_context(|| {
                format!("--reel-m: expected the reel's table position X,Y in metres, like 0.70,0.0; got `{text}`")
            })?;
        table.insert("reel_m", value(Array::from_iter([x, y])));
    } else if !table.contains_key("reel_m") {
        bail!(
            "{}: no table.reel_m yet: give the reel's position on the table with --reel-m X,Y (metres, in the frame of the points' x_m,y_m)",
            calibration.display()
        );
    }
    Ok(())
}

/// The calibration as it will be, with an identity homography standing in
/// for the one not fitted yet: the fit needs its camera (intrinsics, size).
fn provisional_calibration(doc: &DocumentMut, calibration: &Path) -> anyhow::Result<Calibration> {
    let mut provisional = doc.clone();
    let t = section(&mut provisional, "table");
    if !t.contains_key("pixel_to_table") {
        t.insert(
            "pixel_to_table",
            matrix([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        );
    }
    Ok(Calibration::from_toml_str(
        &provisional.to_string(),
        &calibration.display().to_string(),
    )?)
}

/// Refuses correspondences whose pixel lies outside the camera's image: they
/// were taken with another camera or at another size. Lines are the CSV's
/// (the header is line 1).
fn check_pixels_inside(cal: &Calibration, pts: &[[f64; 4]], points: &Path, calibration: &Path) -> anyhow::Result<()> {
    let (w, h) = (f64::from(cal.camera.width_px), f64::from(cal.camera.height_px));
    for (k, p) in pts.iter().enumerate() {
        if !(0.0..w).contains(&p[0]) || !(0.0..h).contains(&p[1]) {
            bail!(
                "{}:{}: pixel ({}, {}) is outside the {w}x{h} px image of {}: the points were taken with another camera or size",
                points.display(),
                k + 2,
                p[0],
                p[1],
                calibration.display()
            );
        }
    }
    Ok(())
}

/// `calibrate colors`: HSV ranges from a frame's red markers, printed; with
/// `calibration`, also written to `markers.hsv_ranges` if the image sizes agree.
fn run_colors(frame: &Path, calibration: Option<&Path>) -> anyhow::Result<()> {
    let c = suggest_colors(frame)?;
    for (k, b) in c.blobs.iter().enumerate() {
        println!("red blob {}: centroid ({:.1}, {:.1}) px, {} px", k + 1, b.0, b.1, b.2);
    }
    if c.blobs.len() != 2 {
        eprintln!(
            "warning: {} red blobs in {} (the rig has 2 markers): check the ranges against the markers only",
            c.blobs.len(),
            frame.display()
        );
    }
    println!("[markers]\nhsv_ranges = {}", hsv_ranges(&c.ranges));
    let Some(path) = calibration else {
        return Ok(());
    };
    let mut doc = read_doc(path)?;
    let camera = section(&mut doc, "camera");
    let size = (
        camera.get("width_px").and_then(Item::as_integer),
        camera.get("height_px").and_then(Item::as_integer),
    );
    if let (Some(w), Some(h)) = size {
        if (w, h) != (i64::from(c.size.0), i64::from(c.size.1)) {
            bail!(
                "{} is {}x{} px but {} is for {w}x{h} px images: nothing written",
                frame.display(),
                c.size.0,
                c.size.1,
                path.display()
            );
        }
    }
    section(&mut doc, "markers").insert("hsv_ranges", value(hsv_ranges(&c.ranges)));
    write_doc(path, &doc)?;
    println!("wrote markers.hsv_ranges to {}", path.display());
    Ok(())
}

/// `[[[h, s, v] low, [h, s, v] high], ...]` as a TOML array.
fn hsv_ranges(ranges: &[[[u8; 3]; 2]]) -> Array {
    Array::from_iter(
        ranges
            .iter()
            .map(|r| Array::from_iter(r.iter().map(|hsv| Array::from_iter(hsv.iter().map(|&x| i64::from(x)))))),
    )
}

fn matrix(m: [[f64; 3]; 3]) -> Item {
    value(Array::from_iter(
        m.iter().map(|row| Array::from_iter(row.iter().copied())),
    ))
}

fn read_points(path: &Path) -> anyhow::Result<Vec<[f64; 4]>> {
    let name = path.display().to_string();
    let mut rdr = csv::Reader::from_path(path).with_context(|| format!("cannot read {name}"))?;
    let header = rdr.headers().with_context(|| format!("{name}:1: no header"))?.clone();
    let cols: Vec<usize> = ["u_px", "v_px", "x_m", "y_m"]
        .iter()
        .map(|c| {
            header
                .iter()
                .position(|h| h == *c)
                .with_context(|| format!("{name}:1: missing column `{c}`"))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec.with_context(|| format!("{name}: unreadable row"))?;
        let line = rec.position().map_or(0, |p| p.line());
        let mut p = [0.0; 4];
        for (k, &c) in cols.iter().enumerate() {
            p[k] = rec
                .get(c)
                .unwrap_or("")
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .with_context(|| {
                    format!(
                        "{name}:{line}: column {} is not a number",
                        ["u_px", "v_px", "x_m", "y_m"][k]
                    )
                })?;
        }
        out.push(p);
    }
    Ok(out)
}
