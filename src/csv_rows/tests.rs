use super::run::{FrameTimeRow, TrackingRow};
use super::*;
use crate::vision::replay::Row;
use crate::vision::track::{FrameTrack, Observation};

fn read_back(p: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(p).expect("read");
    let h = r.headers().expect("header").iter().map(str::to_owned).collect();
    let rows = r
        .records()
        .map(|x| x.expect("row").iter().map(str::to_owned).collect())
        .collect();
    (h, rows)
}

#[test]
fn a_file_has_its_header_before_any_row_and_rows_under_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("t.csv");
    let mut w = create::<FrameTimeRow>(&p).expect("create");
    assert_eq!(std::fs::read_to_string(&p).expect("read"), "frame,t_s\n");
    w.serialize(FrameTimeRow { frame: 7, t_s: 2e-7 }).expect("row");
    w.flush().expect("flush");
    let (_, rows) = read_back(&p);
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0][0], "7");
    assert_eq!(rows[0][1].parse::<f64>().expect("number"), 2e-7);
}

#[test]
fn an_empty_table_still_has_its_header() {
    assert_eq!(text(Vec::<FrameTimeRow>::new()).expect("text"), "frame,t_s\n");
}

#[test]
fn tracking_rows_leave_what_is_unknown_empty_and_invent_nothing() {
    let seen = Observation {
        u_px: 10.5,
        v_px: 20.25,
        x_m: f64::NAN, // a fixed camera's marker without a table angle
        y_m: f64::NAN,
        area_px: 30.0,
    };
    let row = Row {
        track: FrameTrack {
            t_s: 0.5,
            frame: 3,
            climber: Some(seen),
            sub: None,
            psi_rad: None,
        },
        raw: [Some(0.01), None],
        filtered: [None, None],
    };
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("tracking.csv");
    write_all(File::create(&p).expect("create"), [TrackingRow::from(&row)]).expect("write");
    let (h, rows) = read_back(&p);
    let cell = |name: &str| rows[0][h.iter().position(|c| c == name).expect(name)].clone();
    assert_eq!(
        (cell("climber_found"), cell("climber_u_px"), cell("climber_x_m")),
        ("1".into(), "10.5".into(), String::new())
    );
    assert_eq!((cell("sub_found"), cell("sub_u_px")), ("0".into(), String::new()));
    assert_eq!(
        (cell("theta1_raw_rad"), cell("theta2_raw_rad")),
        ("0.01".into(), String::new())
    );
    assert_eq!(cell("theta1_rad"), "");
}
