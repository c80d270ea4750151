//! The evaluation report: JSON layout (headline numbers first), absent values as null,
//! seeded bootstrap intervals, and the Markdown tables laid out like the thesis'.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use wayguard_eval::panoptic::{
    Categories, PanopticImage, PanopticStats, Side, cityscapes_panoptic,
};
use wayguard_eval::report::{BOOTSTRAP_REPLICATES, EvalReport};
use wayguard_eval::segmentation::ConfusionMatrix;

/// Two frames: a road/car/person scene and a prediction that gets the road (IoU 2/3), the
/// car (IoU 3/4) and leaves the person unlabelled.
fn stats() -> (Categories, ConfusionMatrix, PanopticStats) {
    let cats = Categories::cityscapes();
    let inst: Vec<u16> = vec![7, 7, 26000, 26000, 26000, 26000, 24000, 24000];
    let train: Vec<u8> = vec![0, 0, 13, 13, 13, 13, 11, 11];
    let gt = cityscapes_panoptic(&train, &inst, 8, 1).unwrap();
    let classes: Vec<u8> = vec![0, 0, 13, 13, 13, 0, 255, 255];
    let ids: Vec<u32> = vec![0, 0, 1, 1, 1, 0, 0, 0];
    let pred = PanopticImage::from_labels(&classes, &ids, 8, 1, &cats, |_| Some(0.8)).unwrap();
    let mut sem = ConfusionMatrix::cityscapes();
    let mut pan = PanopticStats::new(&cats);
    for _ in 0..2 {
        sem.add(&train, &pred.classes(&cats, Side::Prediction).unwrap())
            .unwrap();
        pan.add(&cats, &gt, &pred).unwrap();
    }
    (cats, sem, pan)
}

fn report(seed: u64) -> EvalReport {
    let (cats, sem, pan) = stats();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    EvalReport::new(&cats, &sem, &pan, BOOTSTRAP_REPLICATES, &mut rng).unwrap()
}

#[test]
fn json_starts_with_the_headline_numbers() {
    let r = report(0);
    let text = serde_json::to_string(&r).unwrap();
    // Key order as written (serde_json's Map would sort it).
    let pos = |k: &str| text.find(&format!("\"{k}\":")).unwrap();
    assert!(text.starts_with("{\"miou\":"), "{text}");
    assert!(pos("miou") < pos("pq") && pos("pq") < pos("sq") && pos("sq") < pos("dq"));
    assert!(pos("dq") < pos("map50") && pos("map50") < pos("classes"));
    assert!(pos("classes") < pos("bootstrap"));
    let back: EvalReport = serde_json::from_str(&text).unwrap();
    assert_eq!(back, r);

    // road IoU (4 / (4 + 2)), car IoU 3/4, person 0; the other 16 classes absent, not 0.
    let iou: Vec<Option<f64>> = r.classes.iter().map(|c| c.iou).collect();
    assert_eq!(iou.iter().flatten().count(), 3);
    assert_eq!(iou[2], None);
    let miou = r.miou.unwrap();
    assert!((miou - (4.0 / 6.0 + 0.75 + 0.0) / 3.0).abs() < 1e-12);
    assert!(text.contains("\"name\":\"building\",\"isthing\":false,\"iou\":null"));
    // PQ: road 2 TP (IoU 4/6 each), car 2 TP (3/4), person 2 FN: All over 3 classes.
    let pq = r.pq.unwrap();
    assert!((pq - (4.0 / 6.0 + 0.75 + 0.0) / 3.0).abs() < 1e-12, "{pq}");
    assert_eq!(r.pq_categories, 3);
    // AP: car found both times (1), person never (0): mAP 0.5; stuff has no AP.
    assert_eq!(r.map50, Some(0.5));
    assert_eq!(r.classes[0].ap50, None);
    assert_eq!(r.classes[13].gt_instances, Some(2));
    assert_eq!(r.classes[16].ap50, None, "train: no instances, no AP");
    assert_eq!(r.images, 2);
}

#[test]
fn bootstrap_rows_follow_the_thesis_and_are_seeded() {
    let r = report(0);
    assert_eq!(r.bootstrap.replicates, 10_000);
    let labels: Vec<&str> = r.bootstrap.rows.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels[..3],
        [
            "AP@0.5 (thing classes)",
            "PQ (all classes)",
            "PQ (thing only)"
        ]
    );
    assert!(labels.contains(&"SQ (thing only)") && labels.contains(&"DQ (all classes)"));
    let ap = r.bootstrap.rows[0].ci.unwrap();
    assert_eq!(r.bootstrap.rows[0].classes, 2);
    assert_eq!(ap.mean, 0.5);
    // Resampling {1, 0}: replicate means are 0, 0.5 or 1, so the interval is [0, 1].
    assert_eq!((ap.lo95, ap.hi95), (0.0, 1.0));
    let pq_all = r
        .bootstrap
        .rows
        .iter()
        .find(|r| r.metric == "pq_all")
        .unwrap();
    assert_eq!(pq_all.ci.unwrap().mean, r.pq.unwrap());
    assert_eq!(r, report(0), "same seed, same report");
}

#[test]
fn markdown_has_the_thesis_tables() {
    let md = report(0).markdown();
    for line in [
        "| Metric | Value |",
        "| mIoU (mean IoU) | 0.4722 |",
        "| mAP@0.5 (mean AP) | 0.5000 |",
        "| Class | Class ID | AP@0.5 |",
        "| Person | 11 | 0.0000 |",
        "| Car | 13 | 1.0000 |",
        "| Train | 16 | n/a |",
        "| Metric | Mean | 95% CI Lower | 95% CI Upper |",
        "| AP@0.5 (thing classes) | 0.5000 | 0.0000 | 1.0000 |",
        "| Traffic light | 6 | stuff | n/a | n/a | n/a | n/a | n/a | 0 | 0 | 0 |",
    ] {
        assert!(md.contains(line), "missing {line:?} in\n{md}");
    }
}

#[test]
fn mismatched_inputs_are_refused() {
    let (cats, _, pan) = stats();
    let sem = ConfusionMatrix::new(5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert!(EvalReport::new(&cats, &sem, &pan, 10, &mut rng).is_err());
}

#[test]
fn per_class_iou_intervals_resample_frames_and_leave_the_class_macro_rows_alone() {
    let base = report(3);
    // Road: frame 0 perfect (10 of 10), frame 1 half wrong (5 TP, 5 FN); car: IoU 3/4 in both
    // frames; every other class absent.
    let mut frames = vec![vec![(0u64, 0u64, 0u64); 19]; 2];
    frames[0][0] = (10, 0, 0);
    frames[1][0] = (5, 0, 5);
    frames[0][13] = (3, 1, 0);
    frames[1][13] = (3, 0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let plain = EvalReport::new(
        &Categories::cityscapes(),
        &stats().1,
        &stats().2,
        BOOTSTRAP_REPLICATES,
        &mut rng,
    )
    .unwrap();
    let with = plain.with_iou_intervals(&frames, 2000, &mut rng);
    assert_eq!(with.bootstrap, base.bootstrap);
    // Road's resampled IoU is 1 (frame 0 twice), 15/20 or 1/2 (frame 1 twice).
    let (lo, hi) = with.classes[0].iou_ci95.unwrap();
    assert!(
        (lo - 0.5).abs() < 1e-12 && (hi - 1.0).abs() < 1e-12,
        "{lo} {hi}"
    );
    // Car is 3/4 in every resample; person (IoU 0 in the report, no counts here) and the
    // absent classes get no interval.
    assert_eq!(with.classes[13].iou_ci95, Some((0.75, 0.75)));
    assert_eq!(with.classes[2].iou_ci95, None);
    assert_eq!(with.classes[11].iou_ci95, None);
    // Frames whose class count is wrong leave the report as it was.
    let untouched = base
        .clone()
        .with_iou_intervals(&[vec![(1, 0, 0); 3]], 10, &mut rng);
    assert_eq!(untouched, base);
}
