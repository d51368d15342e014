//! `tetherlab calibrate intrinsics|table|colors`: write calibration files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, Subcommand};

use tetherlab::vision::calibrate::{expand_images, intrinsics, suggest_colors, table_homography};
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
    /// Pixel-to-table homography from `u_px,v_px,x_m,y_m` correspondences; writes `table.pixel_to_table`.
    Table {
        /// Correspondences CSV.
        #[arg(long)]
        points: PathBuf,
        /// Calibration file to update (its intrinsics undistort the pixels first).
        #[arg(long)]
        calibration: PathBuf,
    },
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

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    match args.what {
        What::Intrinsics {
            images,
            chessboard,
            square_mm,
            calibration,
        } => {
            let (cols, rows) = chessboard
                .split_once('x')
                .and_then(|(a, b)| Some((a.parse::<i32>().ok()?, b.parse::<i32>().ok()?)))
                .filter(|&(a, b)| a >= 2 && b >= 2)
                .with_context(|| format!("--chessboard: expected inner corners like 9x6, got `{chessboard}`"))?;
            if !(square_mm > 0.0 && square_mm.is_finite()) {
                bail!("--square-mm must be > 0, got {square_mm}");
            }
            let paths = expand_images(&images)?;
            let r = intrinsics(&paths, (cols, rows), square_mm * 1e-3)?;
            for p in &r.not_found {
                eprintln!("{}: chessboard {chessboard} not found; image not used", p.display());
            }
            let mut doc = read_doc(&calibration)?;
            let camera = section(&mut doc, "camera");
            camera.entry("mounting").or_insert_with(|| "co-rotating".into());
            camera.insert("width_px".into(), i64::from(r.size.0).into());
            camera.insert("height_px".into(), i64::from(r.size.1).into());
            for (k, v) in [("fx", r.fx), ("fy", r.fy), ("cx", r.cx), ("cy", r.cy)] {
                camera.insert(k.into(), v.into());
            }
            camera.insert(
                "dist".into(),
                toml::Value::Array(r.dist.iter().map(|d| (*d).into()).collect()),
            );
            write_doc(&calibration, &doc)?;
            println!("RMS reprojection error {:.4} px from {} images; fx {:.2} fy {:.2} cx {:.2} cy {:.2}; wrote [camera] to {}", r.rms_px, r.used.len(), r.fx, r.fy, r.cx, r.cy, calibration.display());
        }
        What::Table { points, calibration } => {
            let mut doc = read_doc(&calibration)?;
            let pts = read_points(&points)?;
            let mut provisional = doc.clone();
            section(&mut provisional, "table")
                .entry("pixel_to_table")
                .or_insert_with(|| {
                    toml::Value::try_from([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
                        .unwrap_or(toml::Value::Boolean(false))
                });
            let cal = Calibration::from_toml_str(&toml::to_string(&provisional)?, &calibration.display().to_string())?;
            let (h, residuals) = table_homography(&cal, &pts)?;
            for (k, r) in residuals.iter().enumerate() {
                println!("point {} ({}:{}): residual {r:.3} mm", k + 1, points.display(), k + 2);
            }
            section(&mut doc, "table").insert("pixel_to_table".into(), toml::Value::try_from(h)?);
            write_doc(&calibration, &doc)?;
            println!("wrote table.pixel_to_table to {}", calibration.display());
        }
        What::Colors { frame, calibration } => {
            let ranges = suggest_colors(&frame)?;
            println!("[markers]\nhsv_ranges = {}", toml::Value::try_from(&ranges)?);
            if let Some(path) = calibration {
                let mut doc = read_doc(&path)?;
                section(&mut doc, "markers").insert("hsv_ranges".into(), toml::Value::try_from(&ranges)?);
                write_doc(&path, &doc)?;
                println!("wrote markers.hsv_ranges to {}", path.display());
            }
        }
    }
    Ok(())
}

fn read_doc(path: &Path) -> anyhow::Result<toml::Table> {
    if !path.exists() {
        return Ok(toml::Table::new());
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    text.parse::<toml::Table>()
        .with_context(|| format!("{} is not valid TOML", path.display()))
}

fn write_doc(path: &Path, doc: &toml::Table) -> anyhow::Result<()> {
    std::fs::write(path, toml::to_string(doc)?).with_context(|| format!("cannot write {}", path.display()))
}

fn section<'a>(doc: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
    let v = doc
        .entry(name)
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if !v.is_table() {
        *v = toml::Value::Table(toml::Table::new());
    }
    match v {
        toml::Value::Table(t) => t,
        _ => unreachable!("just made a table"),
    }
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
