//! The replay of `motion.csv` on hand-made files whose every step time is
//! worked out below.

use super::*;

const HEADER: &str =
    "host_s,event,axis,clock,dir,interval,count,add,position,clock_hz,steps_per_unit,value_at_zero,detail\n";

fn replay(rows: &str) -> Result<Executed, ExecutedError> {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("motion.csv");
    std::fs::write(&p, format!("{HEADER}{rows}")).expect("write");
    Executed::read(&p)
}

#[test]
fn segments_a_late_first_position_a_cut_and_a_shutdown_give_every_step() {
    // Steps at 1100, 1210, 1330 (interval 100, growing by 10), queued before
    // the first telemetry sample says the reel is at 5 at 1050; then 4 steps
    // back every 50 ticks from 1330 (1380 .. 1530), cut after 1440 (the MCU
    // kept 1430, at 6); 2 steps forward every 200 ticks from 1430 (1630,
    // 1830), the second after the shutdown at 1700.
    let e = replay(
        "0,reset_step_clock,reel,1000,,,,,,,,,\n\
         0,segment,reel,,forward,100,3,10,,,,,\n\
         0,position,reel,1050,,,,,5,,,,\n\
         0,origin,,1000,,,,,,1000000,,,\n\
         0,scale,reel,,,,,,,,20000,0.04,\n\
         0,segment,reel,,backward,50,4,0,,,,,\n\
         0,replace_after,reel,1440,,,,,,,,,\n\
         0,replaced,reel,1430,,,,,6,,,,\n\
         0,segment,reel,,forward,200,2,0,,,,,\n\
         0,shutdown,,1700,,,,,,,,,\n",
    )
    .expect("replays");
    let at = |c| e.position_at(Axis::Reel, c);
    let want = [
        (1049, None),
        (1050, Some(5)),
        (1100, Some(6)),
        (1209, Some(6)),
        (1210, Some(7)),
        (1330, Some(8)),
        (1380, Some(7)),
        (1429, Some(7)),
        (1430, Some(6)),
        (1600, Some(6)),
        (1630, Some(7)),
        (5000, Some(7)),
    ];
    for (c, p) in want {
        assert_eq!(at(c), p, "at clock {c}");
    }
    assert_eq!(e.run_time_s(1_001_000), 1.0);
    assert_eq!(
        e.scale[Axis::Reel],
        Some(crate::link::scale::AxisScale::recorded(20000.0, 0.04))
    );
}

#[test]
fn a_homing_is_unknown_until_it_ends_and_a_halt_until_the_next_position() {
    let e = replay(
        "0,origin,,0,,,,,,1000,,,\n\
         0,position,reel,10,,,,,-40,,,,\n\
         0,home,reel,,,,,,,,,,\n\
         0,homed,reel,500,,,,,0,,,,\n\
         0,reset_step_clock,reel,600,,,,,,,,,\n\
         0,segment,reel,,forward,10,10,0,,,,,\n\
         0,halt,reel,,,,,,,,,,\n\
         0,position,reel,655,,,,,3,,,,\n",
    )
    .expect("replays");
    let at = |c| e.position_at(Axis::Reel, c);
    assert_eq!(at(10), Some(-40));
    assert_eq!(at(300), None, "homing");
    assert_eq!(at(500), Some(0));
    assert_eq!(at(620), Some(2));
    // The halt came after the third step: the MCU says 3 at 655, and nothing after.
    assert_eq!(at(640), Some(3), "the step at 640 was cancelled: 3 since 630");
    assert_eq!(at(900), Some(3));
}

#[test]
fn a_bad_row_is_named_by_its_line_and_field() {
    let e = replay(
        "0,origin,,0,,,,,,1000,,,\n\
         0,reset_step_clock,reel,0,,,,,,,,,\n\
         0,segment,reel,,sideways,10,1,0,,,,,\n",
    )
    .expect_err("a bad direction");
    assert_eq!(e.line, 4);
    assert!(e.to_string().contains("`dir` Some(\"sideways\")"), "{e}");
    let e = replay("0,segment,reel,,forward,10,1,0,,,,,\n").expect_err("no step clock");
    assert!(
        e.to_string().ends_with(":2: a segment before its axis's step clock"),
        "{e}"
    );
    let e = replay("0,reset_step_clock,reel,0,,,,,,,,,\n").expect_err("no origin");
    assert!(e.to_string().contains("no `origin` row"), "{e}");
}
