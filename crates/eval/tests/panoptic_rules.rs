//! One hand-built case per panopticapi PQ rule, AP@0.5 hand cases, the Cityscapes ground
//! truth conversion, and every validation error. Images are single rows, so a case reads as
//! a list of pixel runs.

use wayguard_eval::panoptic::{
    Categories, Category, Group, IOU_THRESHOLD, PanopticError, PanopticImage, PanopticStats,
    PqCounts, Segment, Side, VOID, cityscapes_panoptic,
};

const CAR: u32 = 1;
const ROAD: u32 = 2;
const PERSON: u32 = 3;
/// Category positions in `cats()`.
const CAR_I: usize = 0;
const ROAD_I: usize = 1;
const PERSON_I: usize = 2;

fn cats() -> Categories {
    let c = |id, name: &str, isthing| Category {
        id,
        name: name.into(),
        isthing,
    };
    Categories::new(vec![
        c(CAR, "car", true),
        c(ROAD, "road", false),
        c(PERSON, "person", true),
    ])
    .unwrap()
}

fn seg(id: u32, category_id: u32) -> Segment {
    Segment {
        id,
        category_id,
        iscrowd: false,
        score: None,
    }
}

fn crowd(id: u32, category_id: u32) -> Segment {
    Segment {
        iscrowd: true,
        ..seg(id, category_id)
    }
}

fn scored(id: u32, category_id: u32, score: f32) -> Segment {
    Segment {
        score: Some(score),
        ..seg(id, category_id)
    }
}

/// A one-row image from runs of (segment id, length).
fn row(runs: &[(u32, usize)], segments: Vec<Segment>) -> PanopticImage {
    let ids: Vec<u32> = runs
        .iter()
        .flat_map(|&(id, n)| std::iter::repeat_n(id, n))
        .collect();
    PanopticImage {
        width: ids.len(),
        height: 1,
        ids,
        segments,
    }
}

fn score(gt: &PanopticImage, pred: &PanopticImage) -> PanopticStats {
    PanopticStats::image(&cats(), gt, pred).unwrap()
}

fn tfn(s: &PanopticStats, i: usize) -> (u64, u64, u64) {
    (s.pq[i].tp, s.pq[i].fp, s.pq[i].fn_)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn a_match_needs_iou_strictly_above_one_half() {
    assert_eq!(IOU_THRESHOLD, 0.5);
    // gt car 2 px inside a 4 px car prediction, the rest on road: IoU = 2 / 4 = 0.5 exactly.
    let gt = row(&[(10, 2), (20, 2)], vec![seg(10, CAR), seg(20, ROAD)]);
    let pred = row(&[(5, 4)], vec![seg(5, CAR)]);
    let s = score(&gt, &pred);
    assert_eq!(tfn(&s, CAR_I), (0, 1, 1), "IoU 0.5 is not a match");
    assert_eq!(s.pq[CAR_I].pq_sq_dq(), Some((0.0, 0.0, 0.0)));
    // One more pixel of overlap in 100: IoU 0.51 matches and adds exactly 0.51.
    let gt = row(&[(10, 51), (20, 49)], vec![seg(10, CAR), seg(20, ROAD)]);
    let pred = row(&[(5, 100)], vec![seg(5, CAR)]);
    let s = score(&gt, &pred);
    assert_eq!(tfn(&s, CAR_I), (1, 0, 0));
    assert!(close(s.pq[CAR_I].iou_sum, 0.51));
    assert_eq!(tfn(&s, ROAD_I), (0, 0, 1));
}

#[test]
fn a_match_needs_the_same_category() {
    let gt = row(&[(10, 4)], vec![seg(10, CAR)]);
    let pred = row(&[(5, 4)], vec![seg(5, PERSON)]);
    let s = score(&gt, &pred);
    assert_eq!(tfn(&s, CAR_I), (0, 0, 1));
    assert_eq!(tfn(&s, PERSON_I), (0, 1, 0));
}

#[test]
fn the_union_leaves_out_the_predictions_overlap_with_void() {
    // The same geometry as the 0.5 case, but the 2 extra predicted pixels lie on VOID:
    // union = 4 + 2 - 2 - 2 = 2, IoU = 1.
    let gt = row(&[(10, 2), (VOID, 2)], vec![seg(10, CAR)]);
    let pred = row(&[(5, 4)], vec![seg(5, CAR)]);
    let s = score(&gt, &pred);
    assert_eq!(tfn(&s, CAR_I), (1, 0, 0));
    assert!(close(s.pq[CAR_I].iou_sum, 1.0));
    // VOID under the gt's own pixels? There is none by definition; VOID under an unrelated
    // part of the prediction still shrinks the union: 3 on gt, 1 on road, 2 on VOID.
    let gt = row(
        &[(10, 3), (20, 1), (VOID, 2)],
        vec![seg(10, CAR), seg(20, ROAD)],
    );
    let s = score(&gt, &row(&[(5, 6)], vec![seg(5, CAR)]));
    assert!(close(s.pq[CAR_I].iou_sum, 3.0 / 4.0));
}

#[test]
fn crowd_ground_truth_is_never_matched_nor_missed() {
    // A prediction identical to a crowd region: IoU 1, but no TP, no FN, and (lying wholly
    // on crowd of its class) no FP: the category has nothing and is skipped.
    let gt = row(&[(10, 4)], vec![crowd(10, CAR)]);
    let pred = row(&[(5, 4)], vec![seg(5, CAR)]);
    let s = score(&gt, &pred);
    assert_eq!(tfn(&s, CAR_I), (0, 0, 0));
    assert_eq!(s.pq[CAR_I].pq_sq_dq(), None);
    assert_eq!(s.group(&cats(), Group::All).pq, None);
    // An unpredicted crowd region is no FN either.
    let s = score(&gt, &row(&[(VOID, 4)], vec![]));
    assert_eq!(tfn(&s, CAR_I), (0, 0, 0));
}

#[test]
fn an_unmatched_prediction_mostly_on_void_is_no_false_positive() {
    // 3 of 5 predicted pixels on VOID: ignored.
    let gt = row(&[(VOID, 3), (20, 2)], vec![seg(20, ROAD)]);
    let s = score(&gt, &row(&[(5, 5)], vec![seg(5, CAR)]));
    assert_eq!(tfn(&s, CAR_I), (0, 0, 0));
    assert_eq!(tfn(&s, ROAD_I), (0, 0, 1));
    // Exactly half on VOID: "more than half" fails, so it is a FP.
    let gt = row(&[(VOID, 2), (20, 2)], vec![seg(20, ROAD)]);
    let s = score(&gt, &row(&[(5, 4)], vec![seg(5, CAR)]));
    assert_eq!(tfn(&s, CAR_I), (0, 1, 0));
}

#[test]
fn an_unmatched_prediction_mostly_on_crowd_of_its_class_is_no_false_positive() {
    // 2 px on car crowd + 1 on VOID + 2 on road: (2 + 1) / 5 > 0.5, ignored.
    let gt = row(
        &[(10, 2), (VOID, 1), (20, 2)],
        vec![crowd(10, CAR), seg(20, ROAD)],
    );
    let s = score(&gt, &row(&[(5, 5)], vec![seg(5, CAR)]));
    assert_eq!(tfn(&s, CAR_I), (0, 0, 0));
    // The same pixels predicted as person: crowd of another class does not count,
    // 1 / 5 on VOID only, a FP.
    let s = score(&gt, &row(&[(5, 5)], vec![seg(5, PERSON)]));
    assert_eq!(tfn(&s, PERSON_I), (0, 1, 0));
    // panopticapi keeps only the last crowd segment of a category (its crowd_labels_dict is
    // overwritten): 3 px on the first car crowd, 1 on the second, 1 on road -> 1 / 5, a FP.
    let gt = row(
        &[(10, 3), (11, 1), (20, 1)],
        vec![crowd(10, CAR), crowd(11, CAR), seg(20, ROAD)],
    );
    let s = score(&gt, &row(&[(5, 5)], vec![seg(5, CAR)]));
    assert_eq!(tfn(&s, CAR_I), (0, 1, 0));
    let gt = row(
        &[(10, 3), (11, 1), (20, 1)],
        vec![crowd(11, CAR), crowd(10, CAR), seg(20, ROAD)],
    );
    let s = score(&gt, &row(&[(5, 5)], vec![seg(5, CAR)]));
    assert_eq!(
        tfn(&s, CAR_I),
        (0, 0, 0),
        "now the 3 px crowd is the last one"
    );
}

#[test]
fn categories_without_tp_fp_fn_are_skipped() {
    let gt = row(&[(20, 4)], vec![seg(20, ROAD)]);
    let pred = row(&[(7, 4)], vec![seg(7, ROAD)]);
    let s = score(&gt, &pred);
    let all = s.group(&cats(), Group::All);
    assert_eq!((all.pq, all.categories), (Some(1.0), 1));
    assert_eq!(s.group(&cats(), Group::Things).pq, None);
    // A missed car makes car count with PQ 0: the mean halves.
    let gt = row(&[(20, 4), (10, 2)], vec![seg(20, ROAD), seg(10, CAR)]);
    let pred = row(&[(7, 4), (VOID, 2)], vec![seg(7, ROAD)]);
    let all = score(&gt, &pred).group(&cats(), Group::All);
    assert_eq!((all.pq, all.categories), (Some(0.5), 2));
}

#[test]
fn all_things_and_stuff_are_means_over_their_categories() {
    // road: a perfect TP. car: one TP with IoU 3/4 (car 10) and one FN (car 11).
    let gt = row(
        &[(20, 4), (10, 4), (11, 2)],
        vec![seg(20, ROAD), seg(10, CAR), seg(11, CAR)],
    );
    let pred = row(
        &[(7, 4), (5, 3), (VOID, 3)],
        vec![seg(7, ROAD), seg(5, CAR)],
    );
    let s = score(&gt, &pred);
    let c = cats();
    let (things, stuff, all) = (
        s.group(&c, Group::Things),
        s.group(&c, Group::Stuff),
        s.group(&c, Group::All),
    );
    // car: PQ = 0.75 / (1 + 0.5), SQ = 0.75, DQ = 1 / 1.5.
    assert!(close(things.pq.unwrap(), 0.5));
    assert!(close(things.sq.unwrap(), 0.75));
    assert!(close(things.dq.unwrap(), 2.0 / 3.0));
    assert_eq!(things.categories, 1, "person has nothing and is skipped");
    assert_eq!(
        (stuff.pq, stuff.sq, stuff.dq),
        (Some(1.0), Some(1.0), Some(1.0))
    );
    assert!(close(all.pq.unwrap(), 0.75));
    assert!(close(all.sq.unwrap(), 0.875));
    assert!(close(all.dq.unwrap(), (1.0 + 2.0 / 3.0) / 2.0));
}

#[test]
fn sq_of_a_category_without_tp_is_zero_and_counts_in_the_mean() {
    // panopticapi: `sq_class = iou / tp if tp != 0 else 0`, and the class stays in the mean.
    let gt = row(&[(20, 4), (10, 2)], vec![seg(20, ROAD), seg(10, CAR)]);
    let pred = row(&[(7, 4), (VOID, 2)], vec![seg(7, ROAD)]);
    let s = score(&gt, &pred);
    assert_eq!(s.pq[CAR_I].pq_sq_dq(), Some((0.0, 0.0, 0.0)));
    assert_eq!(s.group(&cats(), Group::All).sq, Some(0.5));
}

#[test]
fn counts_accumulate_over_images_before_the_ratios() {
    let c = cats();
    let gt = row(&[(10, 4)], vec![seg(10, CAR)]);
    let mut s = PanopticStats::new(&c);
    s.add(&c, &gt, &row(&[(5, 4)], vec![seg(5, CAR)])).unwrap();
    s.add(&c, &gt, &row(&[(VOID, 4)], vec![])).unwrap();
    assert_eq!(s.images, 2);
    // PQ = 1 / (1 + 0.5), not the mean of the images' 1 and 0.
    let pq = s.pq[CAR_I].pq_sq_dq().unwrap().0;
    assert!(close(pq, 2.0 / 3.0));
    // A bad image leaves the accumulated counts alone.
    let before = s.clone();
    assert!(s.add(&c, &gt, &row(&[(9, 4)], vec![])).is_err());
    assert_eq!(s, before);
    assert_eq!(
        s.pq[ROAD_I],
        PqCounts::default(),
        "nothing leaks into other categories"
    );
}

#[test]
fn ap_counts_iou_of_one_half_as_a_match_and_ignores_void_and_crowd() {
    // gt : A car x4 | B car x2 | road x4 | VOID x3 | crowd car x4
    // r (0.95) on road: FP ranked first; p (0.9) on B + 2 road px: IoU 2/4 = 0.5, a TP for
    // AP (>= 0.5) though not for PQ (> 0.5); q (0.8) = A: TP; s (0.7) on VOID and t (0.6)
    // on crowd: ignored. Ranked: FP, TP, TP over 2 instances -> precision envelope 2/3.
    let gt = row(
        &[(10, 4), (11, 2), (20, 4), (VOID, 3), (12, 4)],
        vec![seg(10, CAR), seg(11, CAR), seg(20, ROAD), crowd(12, CAR)],
    );
    let pred = row(
        &[(2, 4), (1, 4), (3, 2), (4, 3), (5, 4)],
        vec![
            scored(1, CAR, 0.9),
            scored(2, CAR, 0.8),
            scored(3, CAR, 0.95),
            scored(4, CAR, 0.7),
            scored(5, CAR, 0.6),
        ],
    );
    let s = score(&gt, &pred);
    let ap = &s.ap[CAR_I];
    assert_eq!(ap.gt_instances, 2, "crowd is not an instance");
    assert_eq!((ap.detections(), ap.true_positives()), (3, 2));
    assert!(close(ap.average_precision().unwrap(), 2.0 / 3.0));
    assert_eq!(s.unscored_predictions, 0);
    assert_eq!(tfn(&s, CAR_I).0, 1, "PQ matches only A");
    assert_eq!(
        s.ap[PERSON_I].average_precision(),
        None,
        "no instances, no AP"
    );
    assert_eq!(s.ap[ROAD_I].detections(), 0, "stuff is not ranked");
}

#[test]
fn ap_matching_is_greedy_by_score() {
    // gt A (4 px) and C (4 px). u (0.4) and w (0.9) each cover half of A (IoU 0.5 both);
    // x (0.7) is C. The higher-scored w takes A, u is a FP ranked last: AP 1. (Had u taken
    // A, w would be a FP ranked first and AP would be 2/3.)
    let gt = row(&[(10, 4), (11, 4)], vec![seg(10, CAR), seg(11, CAR)]);
    let pred = row(
        &[(1, 2), (2, 2), (3, 4)],
        vec![
            scored(1, CAR, 0.4),
            scored(2, CAR, 0.9),
            scored(3, CAR, 0.7),
        ],
    );
    let s = score(&gt, &pred);
    assert_eq!(s.ap[CAR_I].true_positives(), 2);
    assert_eq!(s.ap[CAR_I].average_precision(), Some(1.0));
    // The same with scores swapped between u and w.
    let pred = row(
        &[(1, 2), (2, 2), (3, 4)],
        vec![
            scored(1, CAR, 0.9),
            scored(2, CAR, 0.4),
            scored(3, CAR, 0.7),
        ],
    );
    assert_eq!(score(&gt, &pred).ap[CAR_I].average_precision(), Some(1.0));
    // A missed instance and no detections at all: AP 0 (it has instances).
    let s = score(&gt, &row(&[(VOID, 8)], vec![]));
    assert_eq!(s.ap[CAR_I].average_precision(), Some(0.0));
}

#[test]
fn unscored_thing_predictions_are_counted() {
    let gt = row(&[(10, 4)], vec![seg(10, CAR)]);
    let s = score(&gt, &row(&[(5, 4)], vec![seg(5, CAR)]));
    assert_eq!(s.unscored_predictions, 1);
    assert_eq!(s.ap[CAR_I].average_precision(), Some(1.0));
}

#[test]
fn cityscapes_ground_truth_converts_as_create_panoptic_imgs_does() {
    // road(7), car instance 26001, car without instance (26: crowd), unlabeled (0: VOID),
    // caravan instance 29000 (ignoreInEval: VOID), person instance 24000, sky (23).
    let inst: Vec<u16> = vec![7, 7, 26001, 26001, 26, 0, 29000, 24000, 23];
    let train: Vec<u8> = vec![0, 0, 13, 13, 13, 255, 255, 11, 10];
    let img = cityscapes_panoptic(&train, &inst, 9, 1).unwrap();
    assert_eq!(img.ids, [7, 7, 26001, 26001, 26, 0, 0, 24000, 23]);
    let segs: Vec<(u32, u32, bool)> = img
        .segments
        .iter()
        .map(|s| (s.id, s.category_id, s.iscrowd))
        .collect();
    assert_eq!(
        segs,
        [
            (7, 0, false),
            (23, 10, false),
            (26, 13, true),
            (24000, 11, false),
            (26001, 13, false)
        ]
    );
    let c = Categories::cityscapes();
    img.validate(&c, Side::GroundTruth).unwrap();
    assert_eq!(img.classes(&c, Side::GroundTruth).unwrap(), train);

    let mut bad = train.clone();
    bad[2] = 14;
    assert_eq!(
        cityscapes_panoptic(&bad, &inst, 9, 1).unwrap_err(),
        PanopticError::CityscapesDisagree {
            pixel: 2,
            train_id: 14,
            value: 26001,
            expected: 13
        }
    );
    let e = cityscapes_panoptic(&[255], &[40000], 1, 1).unwrap_err();
    assert_eq!(
        e,
        PanopticError::BadCityscapesValue {
            pixel: 0,
            value: 40000,
            label: 40
        }
    );
    assert!(e.to_string().contains("label id 40"), "{e}");
    assert!(matches!(
        cityscapes_panoptic(&train, &inst, 3, 2),
        Err(PanopticError::LabelLength { .. })
    ));
}

#[test]
fn every_malformed_image_is_a_named_error() {
    let c = cats();
    let gt = row(&[(10, 4)], vec![seg(10, CAR)]);
    let err = |pred: PanopticImage| PanopticStats::image(&c, &gt, &pred).unwrap_err();
    let e = err(row(&[(5, 3), (6, 1)], vec![seg(5, CAR)]));
    assert_eq!(
        e,
        PanopticError::UnlistedSegment {
            side: Side::Prediction,
            id: 6
        }
    );
    assert_eq!(
        e.to_string(),
        "prediction: segment id 6 is in the id map but not in the segment list"
    );
    assert_eq!(
        err(row(&[(5, 4)], vec![seg(5, CAR), seg(6, CAR)])),
        PanopticError::EmptySegment {
            side: Side::Prediction,
            id: 6
        }
    );
    assert_eq!(
        err(row(&[(5, 4)], vec![seg(5, CAR), seg(5, ROAD)])),
        PanopticError::DuplicateSegment {
            side: Side::Prediction,
            id: 5
        }
    );
    assert_eq!(
        err(row(&[(5, 4)], vec![seg(5, 99)])),
        PanopticError::UnknownCategory {
            side: Side::Prediction,
            id: 5,
            category_id: 99
        }
    );
    assert_eq!(
        err(row(&[(5, 4)], vec![seg(5, CAR), seg(VOID, CAR)])),
        PanopticError::VoidSegment {
            side: Side::Prediction
        }
    );
    assert_eq!(
        err(row(&[(5, 4)], vec![scored(5, CAR, f32::NAN)])),
        PanopticError::NanScore {
            side: Side::Prediction,
            id: 5
        }
    );
    assert!(matches!(
        err(row(&[(5, 5)], vec![seg(5, CAR)])),
        PanopticError::SizeMismatch {
            gt_width: 4,
            pred_width: 5,
            ..
        }
    ));
    let mut short = row(&[(5, 4)], vec![seg(5, CAR)]);
    short.ids.pop();
    assert!(matches!(
        err(short),
        PanopticError::IdsLength { len: 3, .. }
    ));
    // Ground truth is held to the same rules.
    let bad_gt = row(&[(10, 3), (11, 1)], vec![seg(10, CAR)]);
    let e = PanopticStats::image(&c, &bad_gt, &row(&[(5, 4)], vec![seg(5, CAR)])).unwrap_err();
    assert_eq!(e.side(), Some(Side::GroundTruth));
    assert!(
        e.to_string().starts_with("ground truth: segment id 11"),
        "{e}"
    );
    // Category tables.
    let dup = Category {
        id: 1,
        name: "x".into(),
        isthing: false,
    };
    assert_eq!(
        Categories::new(vec![dup.clone(), dup]).unwrap_err(),
        PanopticError::DuplicateCategory(1)
    );
}
