//! KITTI raw helpers: calibration parsing and writing, split lines, OXTS poses, and the
//! errors bad files give.

mod common;

use common::*;
use swindepth::data::kitti::{CalibFile, CameraCalib, Oxts, Side, SplitLine, calib_line, poses_from_oxts};

#[test]
fn calibration_round_trips_through_kitti_text() {
    let dir = TempDir::new("calib");
    let p = dir.0.join("calib_velo_to_cam.txt");
    let text = format!(
        "calib_time: 15-Mar-2012 11:37:16\n{}\n{}\n",
        calib_line("R", &[0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0]),
        calib_line("T", &[-0.004069766, -0.07631618, -0.2717806])
    );
    assert!(text.contains("T: -4.069766e-03 -7.631618e-02 -2.717806e-01"), "{text}");
    std::fs::write(&p, text).unwrap();
    let c = CalibFile::read(&p).unwrap();
    let m = c.rigid().unwrap();
    assert_eq!(m[2][0], 1.0);
    assert!((m[1][3] + 0.07631618).abs() < 1e-9);
}

#[test]
fn bad_calibration_names_the_file_and_entry() {
    let dir = TempDir::new("calib-bad");
    let p = dir.0.join("calib_cam_to_cam.txt");
    std::fs::write(&p, "P_rect_02: 1 2 3\nS_rect_02: 1242 375\n").unwrap();
    let err = format!("{:#}", CameraCalib::read(&dir.0, 2).unwrap_err());
    // calib_velo_to_cam.txt is missing, or P_rect_02 is short: either way the file is named.
    assert!(err.contains("calib_"), "{err}");
    std::fs::write(dir.0.join("calib_velo_to_cam.txt"), "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n").unwrap();
    let err = format!("{:#}", CameraCalib::read(&dir.0, 2).unwrap_err());
    assert!(err.contains("calib_cam_to_cam.txt") && err.contains("P_rect_02 has 3 values"), "{err}");
    std::fs::write(&p, "no colon here\n").unwrap();
    let err = format!("{:#}", CalibFile::read(&p).unwrap_err());
    assert!(err.contains("calib_cam_to_cam.txt:1"), "{err}");
}

#[test]
fn split_lines_parse_both_frame_styles_and_reject_garbage() {
    let a = SplitLine::parse("2011_09_26/2011_09_26_drive_0002_sync 69 l").unwrap();
    assert_eq!((a.frame, a.side), (69, Side::Left));
    assert_eq!(a.to_string(), "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l");
    assert_eq!(SplitLine::parse(&a.to_string()).unwrap(), a);
    assert_eq!(SplitLine::parse("x 0000000012 r").unwrap().side, Side::Right);
    for bad in ["x 12", "x twelve l", "x 12 m", ""] {
        assert!(SplitLine::parse(bad).is_err(), "{bad:?} parsed");
    }
}

#[test]
fn oxts_poses_are_relative_to_the_first_record() {
    let o = |lat: f64, lon: f64, yaw: f64| Oxts { lat, lon, alt: 100.0, roll: 0.0, pitch: 0.0, yaw };
    // One millidegree of longitude east at latitude 49 degrees: about 73 m of Mercator x.
    let poses = poses_from_oxts(&[o(49.0, 8.0, 0.0), o(49.0, 8.001, 0.3)]);
    assert!(poses[0][0][3].abs() < 1e-9 && poses[0][1][3].abs() < 1e-9);
    let dx = poses[1][0][3];
    let expect = (49.0f64.to_radians()).cos() * 6378137.0 * 0.001f64.to_radians();
    assert!((dx - expect).abs() < 1e-6, "{dx} vs {expect}");
    assert!((poses[1][1][0] - 0.3f64.sin()).abs() < 1e-12, "yaw about z");
    let dir = TempDir::new("oxts");
    let p = dir.0.join("0000000000.txt");
    std::fs::write(&p, "49.0 8.0 nope").unwrap();
    let err = format!("{:#}", Oxts::read(&p).unwrap_err());
    assert!(err.contains("0000000000.txt"), "{err}");
}
