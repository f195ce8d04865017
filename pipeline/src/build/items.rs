//! Work items from `frames.mcap`: every frame, in (bag, index) order, with its image left in
//! the mapped file until the item is sent.

use dataset_schema::work::{CameraModel, WorkItem};
use dataset_schema::{Dataset, FrameRecord};

use crate::config::Config;
use crate::error::{SalsaError, SalsaResult};

#[derive(Debug, Clone)]
pub struct ItemSpec {
    pub bag: String,
    pub index: u32,
    pub stamp_ns: i64,
    pub frame: FrameRecord,
    camera: CameraModel,
}

impl ItemSpec {
    pub fn key(&self) -> (String, u32) {
        (self.bag.clone(), self.index)
    }
    pub fn item_id(&self) -> String {
        format!("{}/{}", self.bag, self.index)
    }
}

pub struct Frames {
    dataset: Dataset,
    pub items: Vec<ItemSpec>,
}

impl Frames {
    /// The frames of a labelled dataset, each with its robot profile's camera model.
    pub fn open(dataset: Dataset, config: &Config) -> SalsaResult<Self> {
        let err = |what: String| SalsaError::Dataset { path: dataset.frames_path().to_owned(), what };
        let robots: std::collections::BTreeMap<&str, &str> = dataset.metadata().bags.iter().map(|b| (b.name.as_str(), b.robot.as_str())).collect();
        let mut items = Vec::with_capacity(dataset.index().frames.len());
        for f in dataset.frames() {
            let frame = f.record.clone();
            let robot = robots.get(frame.bag.as_str()).ok_or_else(|| err(format!("bag {} is not in the metadata", frame.bag)))?;
            let p = config.profile(robot).ok_or_else(|| err(format!("unknown robot {robot}")))?;
            let c = &p.camera;
            let camera = CameraModel {
                width: c.width,
                height: c.height,
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                mount_xyz: c.mount.xyz,
                mount_rpy: c.mount.rpy,
                base_height_m: p.base_height_m,
            };
            items.push(ItemSpec { bag: frame.bag.clone(), index: frame.index, stamp_ns: frame.stamp_ns, frame, camera });
        }
        // The dataset's frames come in (bag, index) order already; the assembly relies on it.
        debug_assert!(items.windows(2).all(|w| w[0].key() < w[1].key()));
        Ok(Self { dataset, items })
    }

    /// The encoded work item of `items[i]`.
    pub fn work_item(&self, i: usize, dataset_seed: u64, options_json: &str) -> SalsaResult<Vec<u8>> {
        let it = &self.items[i];
        let (format, image) = self.image_of(i)?;
        Ok(WorkItem {
            item_id: it.item_id(),
            bag: it.bag.clone(),
            frame_index: it.index,
            stamp_ns: it.stamp_ns,
            dataset_seed,
            waypoints: it.frame.waypoints,
            camera: it.camera.clone(),
            image_format: format.to_owned(),
            image: image.to_vec(),
            options_json: options_json.to_owned(),
        }
        .encode())
    }

    fn image_of(&self, i: usize) -> SalsaResult<(&str, &[u8])> {
        let it = &self.items[i];
        let f = self.dataset.frame(&it.bag, it.index).expect("items are the dataset's frames");
        Ok(self.dataset.image(f)?)
    }
}
