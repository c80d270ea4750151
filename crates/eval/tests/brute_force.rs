//! mIoU and PQ on random label maps against brute-force reference implementations written
//! here from the public definitions (cityscapesScripts, panopticapi `pq_compute`): per-class
//! and per-segment-pair loops over every pixel, no tables, no shared code with the library.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wayguard_eval::panoptic::{
    Categories, Category, Group, PanopticImage, PanopticStats, Segment, VOID,
};
use wayguard_eval::segmentation::ConfusionMatrix;

// ---------------------------------------------------------------- mIoU

/// cityscapesScripts: per class, TP = gt c & pred c; FP = pred c on a gt pixel of another
/// evaluated class; FN = gt c & pred not c (ignored predictions included). `None` where the
/// denominator is 0; the mean skips those.
/// (ground truth, prediction) label maps of one image.
type LabelPair = (Vec<u8>, Vec<u8>);

fn brute_miou(images: &[LabelPair], classes: u8) -> (Vec<Option<f64>>, Option<f64>) {
    let mut ious = Vec::new();
    for c in 0..classes {
        let (mut tp, mut fp, mut fn_) = (0u64, 0u64, 0u64);
        for (gt, pred) in images {
            for i in 0..gt.len() {
                let (g, p) = (gt[i], pred[i]);
                if g == 255 {
                    continue;
                }
                if g == c && p == c {
                    tp += 1;
                } else if g == c {
                    fn_ += 1;
                } else if p == c {
                    fp += 1;
                }
            }
        }
        let d = tp + fp + fn_;
        ious.push(if d == 0 {
            None
        } else {
            Some(tp as f64 / d as f64)
        });
    }
    let present: Vec<f64> = ious.iter().flatten().copied().collect();
    let mean = if present.is_empty() {
        None
    } else {
        Some(present.iter().sum::<f64>() / present.len() as f64)
    };
    (ious, mean)
}

fn label_map(classes: u8, len: usize) -> impl Strategy<Value = Vec<u8>> {
    // Mostly valid classes, some ignore (255).
    prop::collection::vec(prop_oneof![8 => 0..classes, 1 => Just(255u8)], len..=len)
}

fn image_pairs() -> impl Strategy<Value = (u8, Vec<LabelPair>)> {
    (1u8..8, 1usize..60, 1usize..4).prop_flat_map(|(classes, len, n)| {
        (
            Just(classes),
            prop::collection::vec((label_map(classes, len), label_map(classes, len)), n..=n),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn miou_matches_brute_force((classes, images) in image_pairs()) {
        let mut m = ConfusionMatrix::new(classes as usize).unwrap();
        for (g, p) in &images {
            m.add(g, p).unwrap();
        }
        let (ious, mean) = brute_miou(&images, classes);
        prop_assert_eq!(m.iou(), ious);
        match (m.miou(), mean) {
            (Some(a), Some(b)) => prop_assert!((a - b).abs() < 1e-12),
            (a, b) => prop_assert_eq!(a, b),
        }
    }
}

// ---------------------------------------------------------------- PQ

#[derive(Clone, Copy, Default, Debug)]
struct Counts {
    tp: u64,
    fp: u64,
    fn_: u64,
    iou: f64,
}

fn count_where(n: usize, f: impl Fn(usize) -> bool) -> u64 {
    (0..n).filter(|&i| f(i)).count() as u64
}

/// panopticapi's `pq_compute_single_core`, line by line, with areas and intersections by
/// scanning the whole image for every segment and pair.
fn brute_pq_image(
    gt: &PanopticImage,
    pred: &PanopticImage,
    counts: &mut [Counts],
    cats: &[Category],
) {
    let n = gt.ids.len();
    let cat = |id: u32| cats.iter().position(|c| c.id == id).unwrap();
    let inter = |g: u32, p: u32| count_where(n, |i| gt.ids[i] == g && pred.ids[i] == p);
    let mut gt_matched = vec![false; gt.segments.len()];
    let mut pred_matched = vec![false; pred.segments.len()];
    for (gi, g) in gt.segments.iter().enumerate() {
        for (pi, p) in pred.segments.iter().enumerate() {
            let i = inter(g.id, p.id);
            if i == 0 || g.iscrowd || g.category_id != p.category_id {
                continue;
            }
            let ga = count_where(n, |k| gt.ids[k] == g.id);
            let pa = count_where(n, |k| pred.ids[k] == p.id);
            let union = pa + ga - i - inter(VOID, p.id);
            let iou = i as f64 / union as f64;
            if iou > 0.5 {
                let c = &mut counts[cat(g.category_id)];
                c.tp += 1;
                c.iou += iou;
                gt_matched[gi] = true;
                pred_matched[pi] = true;
            }
        }
    }
    let mut crowd_by_cat: Vec<(u32, u32)> = Vec::new();
    for (gi, g) in gt.segments.iter().enumerate() {
        if gt_matched[gi] {
            continue;
        }
        if g.iscrowd {
            crowd_by_cat.retain(|&(c, _)| c != g.category_id);
            crowd_by_cat.push((g.category_id, g.id));
            continue;
        }
        counts[cat(g.category_id)].fn_ += 1;
    }
    for (pi, p) in pred.segments.iter().enumerate() {
        if pred_matched[pi] {
            continue;
        }
        let mut ignored = inter(VOID, p.id);
        if let Some(&(_, crowd_id)) = crowd_by_cat.iter().find(|&&(c, _)| c == p.category_id) {
            ignored += inter(crowd_id, p.id);
        }
        let area = count_where(n, |k| pred.ids[k] == p.id);
        if ignored as f64 / area as f64 > 0.5 {
            continue;
        }
        counts[cat(p.category_id)].fp += 1;
    }
}

/// panopticapi's `pq_average` over one group: (pq, sq, rq, n).
fn brute_average(
    counts: &[Counts],
    cats: &[Category],
    want_thing: Option<bool>,
) -> (f64, f64, f64, usize) {
    let (mut pq, mut sq, mut rq, mut n) = (0.0, 0.0, 0.0, 0);
    for (c, k) in counts.iter().zip(cats) {
        if want_thing.is_some_and(|t| t != k.isthing) {
            continue;
        }
        if c.tp + c.fp + c.fn_ == 0 {
            continue;
        }
        n += 1;
        let d = c.tp as f64 + 0.5 * c.fp as f64 + 0.5 * c.fn_ as f64;
        pq += c.iou / d;
        sq += if c.tp != 0 { c.iou / c.tp as f64 } else { 0.0 };
        rq += c.tp as f64 / d;
    }
    (pq / n as f64, sq / n as f64, rq / n as f64, n)
}

fn categories() -> Vec<Category> {
    let c = |id, name: &str, isthing| Category {
        id,
        name: name.into(),
        isthing,
    };
    vec![
        c(7, "road", false),
        c(8, "sky", false),
        c(24, "person", true),
        c(26, "car", true),
    ]
}

/// A random gt map (rectangles of random segments over VOID, some crowd) and a prediction
/// derived from it (segments relabelled, merged, recategorised, pixels flipped), so that
/// IoUs spread around 0.5.
fn random_pair(seed: u64, w: usize, h: usize, noise: f64) -> (PanopticImage, PanopticImage) {
    let cats = categories();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n_gt = rng.random_range(1..7);
    let mut gt_segs: Vec<Segment> = (0..n_gt)
        .map(|k| {
            let c = &cats[rng.random_range(0..cats.len())];
            Segment {
                id: 100 + k as u32 * 7,
                category_id: c.id,
                iscrowd: c.isthing && rng.random_bool(0.25),
                score: None,
            }
        })
        .collect();
    let mut gt_ids = vec![VOID; w * h];
    for _ in 0..rng.random_range(1..10) {
        let s = gt_segs[rng.random_range(0..gt_segs.len())].id;
        let (x0, y0) = (rng.random_range(0..w), rng.random_range(0..h));
        let (x1, y1) = (rng.random_range(x0..w) + 1, rng.random_range(y0..h) + 1);
        for y in y0..y1 {
            for x in x0..x1 {
                gt_ids[y * w + x] = s;
            }
        }
    }
    gt_segs.retain(|s| gt_ids.contains(&s.id));
    // Each gt segment maps to a prediction segment (sometimes shared, sometimes of another
    // category); VOID maps to VOID or to some segment.
    let n_pred = rng.random_range(1..8);
    let pred_segs: Vec<Segment> = (0..n_pred)
        .map(|k| Segment {
            id: 1 + k as u32,
            category_id: cats[rng.random_range(0..cats.len())].id,
            iscrowd: false,
            score: Some(rng.random()),
        })
        .collect();
    let mut target = |g: u32| -> u32 {
        if g == VOID && rng.random_bool(0.5) {
            VOID
        } else {
            pred_segs[rng.random_range(0..n_pred)].id
        }
    };
    let mut map: Vec<(u32, u32)> = vec![(VOID, target(VOID))];
    for s in &gt_segs {
        map.push((s.id, target(s.id)));
    }
    let mut pred_ids: Vec<u32> = gt_ids
        .iter()
        .map(|g| map.iter().find(|m| m.0 == *g).unwrap().1)
        .collect();
    for p in pred_ids.iter_mut() {
        if rng.random_bool(noise) {
            *p = if rng.random_bool(0.2) {
                VOID
            } else {
                pred_segs[rng.random_range(0..n_pred)].id
            };
        }
    }
    // Half the time, give mapped predictions the gt's category so that matches happen.
    let mut pred_segs = pred_segs;
    for (g, p) in &map {
        if let (Some(gs), Some(ps)) = (
            gt_segs.iter().find(|s| s.id == *g),
            pred_segs.iter_mut().find(|s| s.id == *p),
        ) && rng.random_bool(0.5)
        {
            ps.category_id = gs.category_id;
        }
    }
    pred_segs.retain(|s| pred_ids.contains(&s.id));
    (
        PanopticImage {
            ids: gt_ids,
            width: w,
            height: h,
            segments: gt_segs,
        },
        PanopticImage {
            ids: pred_ids,
            width: w,
            height: h,
            segments: pred_segs,
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn pq_matches_brute_force(
        seed in any::<u64>(),
        images in 1usize..4,
        w in 1usize..14,
        h in 1usize..10,
        noise in 0.0f64..0.5,
    ) {
        let list = categories();
        let cats = Categories::new(list.clone()).unwrap();
        let mut stats = PanopticStats::new(&cats);
        let mut brute = vec![Counts::default(); list.len()];
        for k in 0..images {
            let (gt, pred) = random_pair(seed.wrapping_add(k as u64), w, h, noise);
            stats.add(&cats, &gt, &pred).unwrap();
            brute_pq_image(&gt, &pred, &mut brute, &list);
        }
        for (i, b) in brute.iter().enumerate() {
            let s = &stats.pq[i];
            prop_assert_eq!((s.tp, s.fp, s.fn_), (b.tp, b.fp, b.fn_), "category {}", list[i].name);
            prop_assert!((s.iou_sum - b.iou).abs() < 1e-9);
        }
        for (group, want) in [(Group::All, None), (Group::Things, Some(true)), (Group::Stuff, Some(false))] {
            let got = stats.group(&cats, group);
            let (pq, sq, rq, n) = brute_average(&brute, &list, want);
            prop_assert_eq!(got.categories, n);
            if n == 0 {
                prop_assert_eq!((got.pq, got.sq, got.dq), (None, None, None));
            } else {
                prop_assert!((got.pq.unwrap() - pq).abs() < 1e-12);
                prop_assert!((got.sq.unwrap() - sq).abs() < 1e-12);
                prop_assert!((got.dq.unwrap() - rq).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn random_pairs_exercise_every_rule() {
    // The generator must actually produce matches, misses, false positives, crowd and
    // ignored predictions, or the property above proves little.
    let list = categories();
    let cats = Categories::new(list.clone()).unwrap();
    let (mut tp, mut fp, mut fn_, mut crowd) = (0, 0, 0, 0);
    for seed in 0..300 {
        let (gt, pred) = random_pair(seed, 10, 8, 0.2);
        crowd += gt.segments.iter().filter(|s| s.iscrowd).count();
        let s = PanopticStats::image(&cats, &gt, &pred).unwrap();
        for c in &s.pq {
            tp += c.tp;
            fp += c.fp;
            fn_ += c.fn_;
        }
    }
    assert!(
        tp > 100 && fp > 100 && fn_ > 100 && crowd > 50,
        "{tp} {fp} {fn_} {crowd}"
    );
}
