//! Work items' camera models: the bag's own intrinsics where its metadata records them, the
//! profile's scaled to another resolution of the same aspect ratio, and a located error for
//! an image the model cannot fit. Real datasets written by salsa's writer, real JPEGs.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

mod common;

use common::dataset as written;
use dataset_schema::metadata::CameraInfo;
use dataset_schema::Dataset;
use salsa::build::items::Frames;
use salsa::config::Config;

/// A labelled dataset of one jackal bag whose two frames have `size` images.
fn dataset(name: &str, size: (u32, u32), camera_info: Option<CameraInfo>) -> std::path::PathBuf {
    written(&format!("items-{name}"), 2, size, camera_info)
}

#[test]
fn items_carry_the_bag_s_own_intrinsics_where_it_has_them() {
    let info = CameraInfo {
        topic: "/camera/rgb/camera_info".into(),
        width: 1224,
        height: 370,
        fx: 707.05,
        fy: 707.05,
        cx: 604.08,
        cy: 180.51,
        distortion_model: "plumb_bob".into(),
        d: vec![-0.37, 0.2, 0.0, 0.0, 0.0],
    };
    let config = Config::default();
    let frames = Frames::open(Dataset::open(&dataset("info", (1224, 370), Some(info))).unwrap(), &config).unwrap();
    let c = frames.items[0].camera();
    assert_eq!((c.width, c.height, c.fx, c.fy, c.cx, c.cy), (1224, 370, 707.05, 707.05, 604.08, 180.51));
    // The mount stays the profile's: CameraInfo says nothing of where the camera is.
    assert_eq!(c.mount_xyz, config.robot.jackal.camera.mount.xyz);
    assert_eq!((c.intrinsics_source.as_str(), c.mount_source.as_str()), ("camera_info", "profile"));
}

/// Each item says where its camera's intrinsics and mount came from, so a worker knows a
/// guess from a measurement (SPEC.md, "Placement").
#[test]
fn items_say_whether_their_camera_is_the_profile_s_assumption_or_given() {
    let sources = |config: &Config| {
        let frames = Frames::open(Dataset::open(&dataset("sources", (1280, 720), None)).unwrap(), config).unwrap();
        let c = frames.items[0].camera();
        (c.intrinsics_source.clone(), c.mount_source.clone())
    };
    assert_eq!(sources(&Config::default()), ("profile".to_owned(), "profile".to_owned()));
    let mount = Config::from_toml("[robot.jackal.camera.mount]\nxyz = [0.25, 0.0, 0.6]\nrpy = [0.0, 0.05, 0.0]\n").unwrap();
    assert_eq!(sources(&mount), ("profile".to_owned(), "config".to_owned()));
    let both = Config::from_toml("[robot.jackal.camera]\nfx = 700.0\nfy = 700.0\n[robot.jackal.camera.mount]\nxyz = [0.25, 0.0, 0.6]\n").unwrap();
    assert_eq!(sources(&both), ("config".to_owned(), "config".to_owned()));
}

#[test]
fn another_resolution_scales_the_profile_only_at_its_aspect_ratio() {
    let config = Config::default();
    let p = &config.robot.jackal.camera;
    let (w, h) = (p.width / 2, p.height / 2);
    let frames = Frames::open(Dataset::open(&dataset("half", (w, h), None)).unwrap(), &config).unwrap();
    let c = frames.items[1].camera();
    assert_eq!((c.width, c.height, c.fx, c.cy), (w, h, p.fx / 2.0, p.cy / 2.0));
    // KITTI's 1224x370 under a 16:9 model: stretching it would make fx and fy disagree.
    let err = Frames::open(Dataset::open(&dataset("kitti", (1224, 370), None)).unwrap(), &config).err().expect("an error").to_string();
    for said in ["a.bag", "/camera/rgb/image_raw/compressed", "frame 0", "1224x370", &format!("{}x{}", p.width, p.height)] {
        assert!(err.contains(said), "{said} not in: {err}");
    }
}

/// Letting the map's pages go changes nothing a reader sees: every image reads back the same
/// bytes after `release_resident`, as often as it is called.
#[test]
fn released_pages_read_back_the_same_bytes() {
    let ds = Dataset::open(&dataset("release", (640, 480), None)).unwrap();
    let before: Vec<Vec<u8>> = ds.frames().map(|f| ds.image(f).unwrap().1.to_vec()).collect();
    assert_eq!(before.len(), 2);
    for _ in 0..3 {
        ds.release_resident();
        let after: Vec<Vec<u8>> = ds.frames().map(|f| ds.image(f).unwrap().1.to_vec()).collect();
        assert_eq!(after, before);
    }
    assert_eq!(image::load_from_memory(&before[0]).unwrap().width(), 640);
}
