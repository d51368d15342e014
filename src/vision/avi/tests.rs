//! The recording format both ways: what the writer writes reads back exactly,
//! and the reader reads what FFmpeg and OpenCV write.

mod reader {
    use super::super::*;
    use crate::vision::jpeg::JpegDecoder;
    use opencv::core::{Mat, Point, Scalar, Size, CV_8UC3};
    use opencv::imgproc;
    use opencv::prelude::*;
    use opencv::videoio::{self, VideoCapture, VideoWriter};
    use std::path::Path;

    const N: usize = 12;

    fn frame(k: usize) -> Mat {
        let mut img =
            Mat::new_rows_cols_with_default(120, 160, CV_8UC3, Scalar::new(20.0, 18.0, 16.0, 0.0)).expect("mat");
        let c = Point::new(30 + 8 * k as i32, 60);
        imgproc::circle(
            &mut img,
            c,
            12,
            Scalar::new(40.0, 35.0, 220.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )
        .expect("circle");
        img
    }

    /// Writes `N` frames with one of OpenCV's writers; `false` if it has no such encoder.
    fn write_with(path: &Path, api: i32, fourcc: [char; 4]) -> bool {
        let cc = VideoWriter::fourcc(fourcc[0], fourcc[1], fourcc[2], fourcc[3]).expect("fourcc");
        let mut w = VideoWriter::new_with_backend(path.display().to_string(), api, cc, 30.0, Size::new(160, 120), true)
            .expect("writer");
        if !w.is_opened().expect("opened") {
            return false;
        }
        for k in 0..N {
            w.write(&frame(k)).expect("write");
        }
        w.release().expect("release");
        true
    }

    /// Every frame of `path` as one of OpenCV's readers decodes it.
    fn frames_by(path: &Path, api: i32) -> Vec<Mat> {
        let mut cap = VideoCapture::from_file(path.display().to_string().as_str(), api).expect("open");
        let mut out = Vec::new();
        let mut m = Mat::default();
        while cap.read(&mut m).expect("read") {
            out.push(m.clone());
        }
        out
    }

    /// Our frames equal OpenCV's own MJPEG reader's (libjpeg as ours) exactly,
    /// and are nearest to FFmpeg's frame of the same number (another decoder:
    /// its rounding and chroma edges differ).
    fn reads_like_opencv(path: &Path) {
        let mut avi = MjpegAvi::open(path).expect("an MJPEG AVI");
        assert!((avi.fps() - 30.0).abs() < 1e-6, "fps {}", avi.fps());
        assert_eq!(avi.size_px(), (160, 120));
        let mut dec = JpegDecoder::new().expect("decoder");
        let (same, ffmpeg) = (
            frames_by(path, videoio::CAP_OPENCV_MJPEG),
            frames_by(path, videoio::CAP_FFMPEG),
        );
        assert_eq!((same.len(), ffmpeg.len()), (N, N));
        let mut k = 0;
        while let Some(j) = avi.next_jpeg().expect("reads") {
            let ours = dec.decode(&j).expect("decodes");
            let ours = ours.data_bytes().expect("bytes");
            assert!(
                ours == same[k].data_bytes().expect("bytes"),
                "frame {k}: as libjpeg decodes it"
            );
            let mean = |m: &Mat| {
                let theirs = m.data_bytes().expect("bytes");
                ours.iter()
                    .zip(theirs)
                    .map(|(a, b)| f64::from(a.abs_diff(*b)))
                    .sum::<f64>()
                    / ours.len() as f64
            };
            let nearest = (0..N).min_by(|&a, &b| mean(&ffmpeg[a]).total_cmp(&mean(&ffmpeg[b])));
            assert_eq!(
                nearest,
                Some(k),
                "frame {k} is FFmpeg's frame {k} (within its rounding)"
            );
            k += 1;
        }
        assert_eq!(k, N, "every frame, in order");
    }

    #[test]
    fn reads_what_ffmpeg_writes() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("ffmpeg.avi");
        assert!(
            write_with(&path, videoio::CAP_FFMPEG, ['M', 'J', 'P', 'G']),
            "FFmpeg writes MJPG"
        );
        reads_like_opencv(&path);
    }

    #[test]
    fn reads_what_opencv_writes() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("opencv.avi");
        assert!(
            write_with(&path, videoio::CAP_OPENCV_MJPEG, ['M', 'J', 'P', 'G']),
            "OpenCV writes MJPG"
        );
        reads_like_opencv(&path);
    }

    #[test]
    fn another_codec_or_another_file_is_refused_by_name() {
        let dir = tempfile::tempdir().expect("tmp");
        let mp4v = dir.path().join("mpeg4.avi");
        assert!(
            write_with(&mp4v, videoio::CAP_FFMPEG, ['F', 'M', 'P', '4']),
            "FFmpeg writes MPEG-4"
        );
        match MjpegAvi::open(&mp4v) {
            Err(AviError::NotMjpeg { codec, .. }) => assert_eq!(codec.to_ascii_uppercase(), "FMP4"),
            other => panic!("expected NotMjpeg, got {other:?}"),
        }
        let text = dir.path().join("notes.avi");
        std::fs::write(&text, "not a video at all").expect("write");
        let e = MjpegAvi::open(&text).expect_err("refused").to_string();
        assert!(e.contains("notes.avi") && e.contains("RIFF"), "{e}");
    }

    #[test]
    fn a_corrupt_frame_size_is_an_error_naming_the_frame() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("v.avi");
        assert!(write_with(&path, videoio::CAP_OPENCV_MJPEG, ['M', 'J', 'P', 'G']));
        let mut bytes = std::fs::read(&path).expect("read");
        // The third frame's chunk: its size field becomes 1 GiB.
        let at = bytes
            .windows(4)
            .enumerate()
            .filter(|(_, w)| w == b"00dc")
            .map(|(i, _)| i)
            .nth(2)
            .expect("a third frame");
        bytes[at + 4..at + 8].copy_from_slice(&(1u32 << 30).to_le_bytes());
        std::fs::write(&path, &bytes).expect("write");
        let mut avi = MjpegAvi::open(&path).expect("opens");
        assert!(avi.next_jpeg().expect("frame 0").is_some());
        assert!(avi.next_jpeg().expect("frame 1").is_some());
        let e = avi.next_jpeg().expect_err("frame 2 is corrupt").to_string();
        assert!(e.contains("frame 2") && e.contains("corrupt"), "{e}");
    }
}

mod writer {
    use super::super::*;
    use crate::vision::source::{FrameSource, VideoFile};
    use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
    use opencv::imgcodecs;
    use opencv::prelude::*;
    use std::path::Path;

    fn jpeg(k: u8) -> Vec<u8> {
        let img = Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::new(f64::from(k) * 20.0, 30.0, 200.0, 0.0))
            .expect("mat");
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", &img, &mut buf, &Vector::new()).expect("encode");
        buf.as_slice().to_vec()
    }

    fn decoded(j: &[u8]) -> Vec<u8> {
        let m = imgcodecs::imdecode(&Vector::<u8>::from_slice(j), imgcodecs::IMREAD_COLOR).expect("decode");
        m.data_bytes().expect("bytes").to_vec()
    }

    fn read_all(path: &Path) -> Vec<Vec<u8>> {
        let mut v = VideoFile::open(path, None).expect("opens");
        let mut dec = crate::vision::jpeg::JpegDecoder::new().expect("decoder");
        let mut out = Vec::new();
        while let Some(mut f) = v.next_frame().expect("reads") {
            out.push(
                f.image(&mut dec)
                    .expect("decodes")
                    .data_bytes()
                    .expect("bytes")
                    .to_vec(),
            );
        }
        out
    }

    #[test]
    fn frames_come_back_exactly_as_decoded_from_their_jpeg() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("v.avi");
        let frames: Vec<Vec<u8>> = (0..5).map(jpeg).collect();
        let mut w = AviWriter::create(&path, 64, 48, 30.0).expect("create");
        for j in &frames {
            w.write_jpeg(j).expect("write");
        }
        assert_eq!(w.frames(), 5);
        w.finish().expect("finish");
        let read = read_all(&path);
        assert_eq!(read.len(), 5);
        for (r, j) in read.iter().zip(&frames) {
            assert!(r == &decoded(j), "pass-through: identical pixels");
        }
    }

    #[test]
    fn a_recording_cut_short_by_a_crash_still_reads() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("v.avi");
        let mut w = AviWriter::create(&path, 64, 48, 30.0).expect("create");
        for k in 0..6 {
            w.write_jpeg(&jpeg(k)).expect("write");
        }
        // No finish(): no index, header sizes zero, as after a crash.
        drop(w);
        let read = read_all(&path);
        assert_eq!(read.len(), 6, "every complete frame");
        for (k, r) in read.iter().enumerate() {
            assert!(r == &decoded(&jpeg(k as u8)), "frame {k}: the pixels written");
        }
        // A crash in the middle of a frame: the frames before it.
        let bytes = std::fs::read(&path).expect("read");
        std::fs::write(&path, &bytes[..bytes.len() - 100]).expect("cut");
        assert_eq!(read_all(&path).len(), 5);
    }
}
