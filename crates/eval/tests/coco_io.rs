//! COCO panoptic files: a write / read round trip, files laid out as cityscapesScripts'
//! `createPanopticImgs` writes them, and each malformed-input error.

use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use wayguard_core::image::{write_gray8, write_rgb};
use wayguard_eval::coco_panoptic::{
    CocoError, CocoEval, CocoWriter, ImageId, MAX_SEGMENT_ID, read_id_png, read_json,
};
use wayguard_eval::panoptic::{
    Categories, Group, PanopticImage, PanopticStats, Segment, Side, cityscapes_panoptic,
};
use wayguard_eval::segmentation::ConfusionMatrix;

/// A fresh scratch folder per test.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wayguard-coco-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_ids(path: &Path, w: usize, h: usize, ids: &[u32]) {
    let rgb: Vec<u8> = ids
        .iter()
        .flat_map(|&id| [id as u8, (id >> 8) as u8, (id >> 16) as u8])
        .collect();
    write_rgb(path, w, h, &rgb).unwrap();
}

/// A small Cityscapes frame (8x4): road, two cars, a crowd car region, a person, VOID.
fn cityscapes_frame(shift: u16) -> PanopticImage {
    #[rustfmt::skip]
    let inst: Vec<u16> = vec![
        23, 23, 23, 23, 23, 23, 0, 0,
        7, 26000 + shift, 26000 + shift, 7, 24000, 24000, 26, 26,
        7, 26000 + shift, 26000 + shift, 7, 24000, 24000, 26, 26,
        7, 7, 7, 7, 7, 26001 + shift, 26001 + shift, 7,
    ];
    let train: Vec<u8> = inst
        .iter()
        .map(|&v| {
            wayguard_core::labels::train_id(
                wayguard_core::labels::label_of_instance_value(v as u32) as u8,
            )
        })
        .collect();
    cityscapes_panoptic(&train, &inst, 8, 4).unwrap()
}

/// A prediction for `cityscapes_frame`: sky and road right, the first car a pixel short, the
/// person missed (predicted as road), the second car right, something on the crowd.
fn prediction(cats: &Categories) -> PanopticImage {
    #[rustfmt::skip]
    let classes: Vec<u8> = vec![
        10, 10, 10, 10, 10, 10, 255, 255,
        0, 13, 13, 0, 0, 0, 13, 13,
        0, 13, 0, 0, 0, 0, 13, 13,
        0, 0, 0, 0, 0, 13, 13, 0,
    ];
    #[rustfmt::skip]
    let inst: Vec<u32> = vec![
        0, 0, 0, 0, 0, 0, 0, 0,
        0, 1, 1, 0, 0, 0, 3, 3,
        0, 1, 0, 0, 0, 0, 3, 3,
        0, 0, 0, 0, 0, 2, 2, 0,
    ];
    PanopticImage::from_labels(&classes, &inst, 8, 4, cats, |i| Some(1.0 - i as f32 / 10.0))
        .unwrap()
}

#[test]
fn written_files_read_back_and_score_like_the_images_in_memory() {
    let dir = scratch("roundtrip");
    let cats = Categories::cityscapes();
    let gts = [cityscapes_frame(0), cityscapes_frame(5)];
    let pred = prediction(&cats);
    // The second frame's car ids differ, so give it its own prediction ids.
    let mut gt_w = CocoWriter::new(&dir.join("gt"), cats.clone(), Side::GroundTruth);
    let mut pred_w = CocoWriter::new(&dir.join("pred"), cats.clone(), Side::Prediction);
    for (k, gt) in gts.iter().enumerate() {
        let stem = format!("town01_000000_00000{k}");
        gt_w.add(
            ImageId::Str(stem.clone()),
            &format!("{stem}_gtFine_panoptic.png"),
            gt,
        )
        .unwrap();
        pred_w
            .add(ImageId::Str(stem.clone()), &format!("{stem}.png"), &pred)
            .unwrap();
    }
    gt_w.finish(&dir.join("gt.json")).unwrap();
    pred_w.finish(&dir.join("pred.json")).unwrap();

    // The JSON has what panopticapi reads, with areas and boxes from the pixels.
    let file = read_json(&dir.join("gt.json")).unwrap();
    assert_eq!(file.categories.len(), 19);
    assert_eq!(file.images.len(), 2);
    let car = file.annotations[0]
        .segments_info
        .iter()
        .find(|s| s.id == 26000)
        .unwrap();
    assert_eq!(
        (car.category_id, car.iscrowd, car.area),
        (13, Some(0), Some(4))
    );
    let bbox: Vec<u64> = car
        .bbox
        .as_ref()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap())
        .collect();
    assert_eq!(bbox, [1, 1, 2, 2]);
    let crowd = file.annotations[0]
        .segments_info
        .iter()
        .find(|s| s.id == 26)
        .unwrap();
    assert_eq!(crowd.iscrowd, Some(1));
    let (ids, w, h) =
        read_id_png(&dir.join("gt/town01_000000_000001_gtFine_panoptic.png")).unwrap();
    assert_eq!((w, h), (8, 4));
    assert_eq!(ids, gts[1].ids);
    let pred_file = read_json(&dir.join("pred.json")).unwrap();
    // Segments in raster order of first appearance: sky, road, then car instance 1.
    assert_eq!(pred_file.annotations[0].segments_info[2].score, Some(0.9));

    // Scoring the files equals scoring the images.
    let eval = CocoEval::open(
        &dir.join("gt.json"),
        &dir.join("gt"),
        &dir.join("pred.json"),
        &dir.join("pred"),
    )
    .unwrap();
    assert_eq!(eval.len(), 2);
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let (semantic, stats) = eval
        .run(|| {
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .unwrap();
    assert_eq!(calls.into_inner(), 2);
    let mut want = PanopticStats::new(&cats);
    let mut want_sem = ConfusionMatrix::cityscapes();
    for gt in &gts {
        want.add(&cats, gt, &pred).unwrap();
        want_sem
            .add(
                &gt.classes(&cats, Side::GroundTruth).unwrap(),
                &pred.classes(&cats, Side::Prediction).unwrap(),
            )
            .unwrap();
    }
    assert_eq!(stats, want);
    assert_eq!(semantic, want_sem);
    // Sanity of the case itself: sky and road match, the person is missed.
    assert_eq!(stats.pq[10].tp, 2);
    assert_eq!(stats.pq[11].fn_, 2);
    assert!(stats.group(&cats, Group::Things).pq.unwrap() > 0.0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn three_byte_ids_round_trip() {
    let dir = scratch("ids");
    let cats = Categories::cityscapes();
    let seg = |id, category_id| Segment {
        id,
        category_id,
        iscrowd: false,
        score: None,
    };
    let img = PanopticImage {
        ids: vec![0x12_3456, 7, 0, MAX_SEGMENT_ID],
        width: 2,
        height: 2,
        segments: vec![seg(0x12_3456, 13), seg(7, 0), seg(MAX_SEGMENT_ID, 1)],
    };
    let mut w = CocoWriter::new(&dir, cats.clone(), Side::Prediction);
    w.add(ImageId::Int(3), "a.png", &img).unwrap();
    w.finish(&dir.join("p.json")).unwrap();
    assert_eq!(read_id_png(&dir.join("a.png")).unwrap().0, img.ids);
    let file = read_json(&dir.join("p.json")).unwrap();
    assert_eq!(file.annotations[0].image_id, ImageId::Int(3));

    let too_big = PanopticImage {
        ids: vec![MAX_SEGMENT_ID + 1],
        width: 1,
        height: 1,
        segments: vec![seg(MAX_SEGMENT_ID + 1, 13)],
    };
    let mut w = CocoWriter::new(&dir, cats.clone(), Side::Prediction);
    let e = w.add(ImageId::Int(4), "b.png", &too_big).unwrap_err();
    assert!(matches!(e, CocoError::IdTooLarge { .. }), "{e}");
    let unlisted = PanopticImage {
        ids: vec![5],
        width: 1,
        height: 1,
        segments: vec![],
    };
    let e = w.add(ImageId::Int(5), "c.png", &unlisted).unwrap_err();
    assert!(
        e.to_string().contains("c.png: prediction: segment id 5"),
        "{e}"
    );
    assert!(
        !dir.join("c.png").exists(),
        "nothing written for a refused image"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A gt / prediction pair written as cityscapesScripts and panopticapi write them (string
/// image ids, `images[]`, colours and supercategories, extra top-level keys; a prediction
/// JSON with neither categories nor areas), as JSON values a test can break.
struct Fixture {
    dir: PathBuf,
    gt: Value,
    pred: Value,
}

const GT_IDS: [u32; 8] = [7, 7, 26001, 26001, 7, 7, 26001, 0];
const PRED_IDS: [u32; 8] = [1, 1, 2, 2, 1, 1, 2, 0];

impl Fixture {
    fn new(name: &str) -> Self {
        let dir = scratch(name);
        write_ids(&dir.join("gt/f_gtFine_panoptic.png"), 4, 2, &GT_IDS);
        write_ids(&dir.join("pred/f.png"), 4, 2, &PRED_IDS);
        let categories: Vec<Value> = wayguard_core::labels::LABELS
            .iter()
            .filter(|l| !l.ignore_in_eval)
            .map(|l| {
                json!({"id": l.train_id, "name": l.name, "color": l.color,
                       "supercategory": l.category, "isthing": l.has_instances as u8})
            })
            .collect();
        let gt = json!({
            "info": {"description": "fixture"},
            "images": [{"id": "f", "file_name": "f_leftImg8bit.png", "width": 4, "height": 2}],
            "annotations": [{
                "image_id": "f",
                "file_name": "f_gtFine_panoptic.png",
                "segments_info": [
                    {"id": 7, "category_id": 0, "area": 4, "bbox": [0, 0, 4, 2], "iscrowd": 0},
                    {"id": 26001, "category_id": 13, "area": 3, "bbox": [2, 0, 2, 2], "iscrowd": 0}
                ]
            }],
            "categories": categories,
        });
        let pred = json!({
            "annotations": [{
                "image_id": "f",
                "file_name": "f.png",
                "segments_info": [{"id": 1, "category_id": 0}, {"id": 2, "category_id": 13}]
            }]
        });
        Self { dir, gt, pred }
    }

    fn eval(&self) -> Result<(ConfusionMatrix, PanopticStats), CocoError> {
        let (gj, pj) = (self.dir.join("gt.json"), self.dir.join("pred.json"));
        std::fs::write(&gj, self.gt.to_string()).unwrap();
        std::fs::write(&pj, self.pred.to_string()).unwrap();
        CocoEval::open(&gj, &self.dir.join("gt"), &pj, &self.dir.join("pred"))?.run(|| ())
    }

    /// The error's message, which must name `file` and contain `what`.
    fn error(&self, file: &str, what: &str) -> String {
        let msg = self.eval().unwrap_err().to_string();
        assert!(msg.contains(file), "{msg:?} does not name {file}");
        assert!(msg.contains(what), "{msg:?} does not say {what:?}");
        msg
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn files_as_cityscapes_scripts_writes_them_score() {
    let f = Fixture::new("cs");
    let (semantic, stats) = f.eval().unwrap();
    let cats = Categories::cityscapes();
    assert_eq!(stats.images, 1);
    assert_eq!(stats.group(&cats, Group::All).pq, Some(1.0));
    assert_eq!(stats.group(&cats, Group::All).categories, 2);
    assert_eq!(semantic.miou(), Some(1.0));
    // No scores in the prediction file: AP still ranks (file order), and says so.
    assert_eq!(stats.unscored_predictions, 1);
    assert_eq!(stats.ap[13].average_precision(), Some(1.0));
}

#[test]
fn malformed_json_names_the_file_and_the_field() {
    let f = Fixture::new("syntax");
    std::fs::write(f.dir.join("broken.json"), "{\"annotations\": [ }").unwrap();
    let e = read_json(&f.dir.join("broken.json")).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("broken.json") && msg.contains("line 1"),
        "{msg}"
    );

    let mut f = Fixture::new("type");
    f.pred["annotations"][0]["segments_info"][1]["category_id"] = json!("car");
    f.error("pred.json", "annotations[0].segments_info[1].category_id");

    let mut f = Fixture::new("missing-field");
    f.gt["annotations"][0]
        .as_object_mut()
        .unwrap()
        .remove("file_name");
    f.error("gt.json", "missing field `file_name`");
}

#[test]
fn gt_field_values_are_checked() {
    let mut f = Fixture::new("iscrowd");
    f.gt["annotations"][0]["segments_info"][1]["iscrowd"] = json!(2);
    f.error(
        "gt.json",
        "annotations[0].segments_info[1].iscrowd: 2, expected 0 or 1",
    );

    let mut f = Fixture::new("no-iscrowd");
    f.gt["annotations"][0]["segments_info"][0]
        .as_object_mut()
        .unwrap()
        .remove("iscrowd");
    f.error(
        "gt.json",
        "annotations[0].segments_info[0].iscrowd: missing",
    );

    let mut f = Fixture::new("isthing");
    f.gt["categories"][3]["isthing"] = json!(3);
    f.error("gt.json", "categories[3].isthing: 3, expected 0 or 1");

    let mut f = Fixture::new("no-categories");
    f.gt.as_object_mut().unwrap().remove("categories");
    f.error("gt.json", "categories: missing or empty");

    let mut f = Fixture::new("area");
    f.gt["annotations"][0]["segments_info"][1]["area"] = json!(5);
    f.error("gt.json", "annotations[0].segments_info[1].area: 5, but");

    let mut f = Fixture::new("dup-image");
    let ann = f.pred["annotations"][0].clone();
    f.pred["annotations"].as_array_mut().unwrap().push(ann);
    f.error(
        "pred.json",
        "annotations[1].image_id: \"f\" repeats annotations[0]",
    );
}

#[test]
fn every_gt_image_needs_a_prediction() {
    let mut f = Fixture::new("missing-pred");
    f.pred["annotations"][0]["image_id"] = json!("g");
    let msg = f.error("gt.json", "no prediction for image_id \"f\"");
    assert!(msg.contains("pred.json"), "{msg}");
}

#[test]
fn missing_and_mismatched_pngs_are_named() {
    let f = Fixture::new("no-png");
    std::fs::remove_file(f.dir.join("pred/f.png")).unwrap();
    f.error("pred/f.png", "No such file");

    let f = Fixture::new("size");
    write_ids(&f.dir.join("pred/f.png"), 2, 4, &PRED_IDS);
    f.error("pred/f.png", "is 2x4 but its ground truth");

    let f = Fixture::new("grey");
    write_gray8(&f.dir.join("pred/f.png"), 4, 2, &[0; 8]).unwrap();
    f.error("pred/f.png", "expected an 8-bit RGB PNG");
}

#[test]
fn segments_must_agree_with_the_png_both_ways() {
    // An id in the PNG that segments_info does not list (panopticapi's KeyError).
    let f = Fixture::new("unlisted");
    let mut ids = PRED_IDS;
    ids[7] = 9;
    write_ids(&f.dir.join("pred/f.png"), 4, 2, &ids);
    let msg = f.error(
        "pred/f.png",
        "segment id 9 is in the id map but not in the segment list",
    );
    assert!(
        msg.contains("pred.json annotations[0], image_id \"f\""),
        "{msg}"
    );

    // A listed segment with no pixels (panopticapi: "presented in JSON and not in PNG").
    let mut f = Fixture::new("empty");
    f.pred["annotations"][0]["segments_info"]
        .as_array_mut()
        .unwrap()
        .push(json!({"id": 3, "category_id": 11}));
    f.error(
        "pred/f.png",
        "segment 3 is in the segment list but has no pixels",
    );

    // The same rules for ground truth.
    let f = Fixture::new("gt-unlisted");
    let mut ids = GT_IDS;
    ids[7] = 24000;
    write_ids(&f.dir.join("gt/f_gtFine_panoptic.png"), 4, 2, &ids);
    f.error("gt/f_gtFine_panoptic.png", "ground truth: segment id 24000");

    let mut f = Fixture::new("category");
    f.pred["annotations"][0]["segments_info"][1]["category_id"] = json!(40);
    f.error("pred/f.png", "segment 2 has unknown category_id 40");
}
