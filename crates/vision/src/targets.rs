//! Training targets from Cityscapes-style ground truth, following Panoptic-DeepLab / deeplab2's
//! `PanopticTargetGenerator`: semantic train ids (255 ignored), a Gaussian heatmap around each
//! thing instance's center of mass, and per-pixel offsets from the pixel to its instance's center.

use wayguard_core::labels::LABELS;

/// Train id that the losses ignore.
pub const IGNORE: u8 = 255;
/// First thing train id (person); things are person..bicycle, train ids 11..=18.
pub const FIRST_THING: u8 = 11;

/// Is this train id a thing class (counted instances)?
pub fn is_thing(train_id: u8) -> bool {
    (FIRST_THING..=18).contains(&train_id)
}

/// Cityscapes labelId -> trainId lookup, from the label table (255 for unused ids).
pub fn train_id_table() -> [u8; 256] {
    let mut t = [IGNORE; 256];
    for l in &LABELS {
        t[l.id as usize] = l.train_id;
    }
    t
}

/// Dense targets at one resolution.
#[derive(Clone, Debug, PartialEq)]
pub struct Targets {
    pub width: usize,
    pub height: usize,
    /// Train ids, 255 ignored.
    pub semantic: Vec<u8>,
    /// Center heatmap in [0, 1].
    pub center: Vec<f32>,
    /// Offsets (dy, dx) in pixels from each pixel to its instance's center, channel-major
    /// (all dy, then all dx); zero off things.
    pub offsets: Vec<f32>,
    /// 1 on pixels of thing instances (where the offset loss applies), else 0.
    pub thing_mask: Vec<f32>,
}

/// Builds the targets from per-pixel train ids and Cityscapes instance ids (classId * 1000 + k
/// for things, plain classId for stuff and for thing crowds, which get no center and no offset
/// as in deeplab2). `sigma` is the heatmap's standard deviation in pixels. Instances of fewer
/// than `min_area` pixels get no center and no offset either (their pixels keep their class):
/// see [`crate::data::MIN_INSTANCE_AREA_AT_260`] for why.
pub fn build(
    width: usize,
    height: usize,
    semantic: &[u8],
    instance_ids: &[u16],
    sigma: f32,
    min_area: usize,
) -> Targets {
    let n = width * height;
    debug_assert_eq!(semantic.len(), n);
    debug_assert_eq!(instance_ids.len(), n);
    // Centers of mass by instance id: sums of y, x and counts. Instance ids are sparse but few
    // per frame; sorting the distinct ids keeps this one pass plus a small lookup.
    let mut ids: Vec<u16> = instance_ids
        .iter()
        .copied()
        .filter(|&id| id >= 1000)
        .collect();
    ids.sort_unstable();
    ids.dedup();
    let mut sums = vec![(0.0f64, 0.0f64, 0usize); ids.len()];
    let slot = |id: u16| ids.binary_search(&id).ok();
    for (p, &id) in instance_ids.iter().enumerate() {
        if id >= 1000
            && is_thing(semantic[p])
            && let Some(k) = slot(id)
        {
            let s = &mut sums[k];
            s.0 += (p / width) as f64;
            s.1 += (p % width) as f64;
            s.2 += 1;
        }
    }
    let centers: Vec<Option<(f32, f32)>> = sums
        .iter()
        .map(|&(sy, sx, c)| {
            (c > 0 && c >= min_area).then(|| ((sy / c as f64) as f32, (sx / c as f64) as f32))
        })
        .collect();

    let mut center = vec![0.0f32; n];
    let radius = (3.0 * sigma).ceil() as i64;
    let two_s2 = 2.0 * sigma * sigma;
    for &(cy, cx) in centers.iter().flatten() {
        let (ry, rx) = (cy.round() as i64, cx.round() as i64);
        for y in (ry - radius).max(0)..=(ry + radius).min(height as i64 - 1) {
            for x in (rx - radius).max(0)..=(rx + radius).min(width as i64 - 1) {
                let d2 = (y as f32 - cy).powi(2) + (x as f32 - cx).powi(2);
                let g = (-d2 / two_s2).exp();
                let c = &mut center[y as usize * width + x as usize];
                *c = c.max(g);
            }
        }
    }

    let mut offsets = vec![0.0f32; 2 * n];
    let mut thing_mask = vec![0.0f32; n];
    for (p, &id) in instance_ids.iter().enumerate() {
        if id < 1000 || !is_thing(semantic[p]) {
            continue;
        }
        if let Some((cy, cx)) = slot(id).and_then(|k| centers[k]) {
            offsets[p] = cy - (p / width) as f32;
            offsets[n + p] = cx - (p % width) as f32;
            thing_mask[p] = 1.0;
        }
    }
    Targets {
        width,
        height,
        semantic: semantic.to_vec(),
        center,
        offsets,
        thing_mask,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_car_gets_a_peak_at_its_center_of_mass_and_offsets_pointing_there() {
        let (w, h) = (20, 10);
        let mut sem = vec![0u8; w * h];
        let mut inst = vec![7u16; w * h];
        // A 4x6 car (train id 13, labelId 26) at rows 2..6, cols 4..10: center (3.5, 6.5).
        for y in 2..6 {
            for x in 4..10 {
                sem[y * w + x] = 13;
                inst[y * w + x] = 26_001;
            }
        }
        let t = build(w, h, &sem, &inst, 2.0, 1);
        let peak = t
            .center
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        assert!([3 * w + 6, 3 * w + 7, 4 * w + 6, 4 * w + 7].contains(&peak.0));
        let n = w * h;
        let p = 2 * w + 4;
        assert_eq!((t.offsets[p], t.offsets[n + p]), (1.5, 2.5));
        assert_eq!(t.thing_mask.iter().sum::<f32>(), 24.0);
        assert_eq!(t.offsets[0], 0.0);
    }

    #[test]
    fn crowds_and_stuff_get_no_center() {
        let (w, h) = (8, 8);
        let sem = vec![11u8; w * h];
        let inst = vec![24u16; w * h]; // a person crowd: classId without an instance number
        let t = build(w, h, &sem, &inst, 2.0, 1);
        assert!(t.center.iter().all(|&c| c == 0.0));
        assert!(t.thing_mask.iter().all(|&m| m == 0.0));
    }

    #[test]
    fn instances_below_the_minimum_area_get_no_center_and_no_offset() {
        let (w, h) = (20, 10);
        let mut sem = vec![0u8; w * h];
        let mut inst = vec![7u16; w * h];
        // A 2x2 person (4 px) and a 4x4 car (16 px).
        for (y, x) in [(1, 1), (1, 2), (2, 1), (2, 2)] {
            sem[y * w + x] = 11;
            inst[y * w + x] = 24_001;
        }
        for y in 4..8 {
            for x in 10..14 {
                sem[y * w + x] = 13;
                inst[y * w + x] = 26_001;
            }
        }
        let t = build(w, h, &sem, &inst, 1.0, 5);
        assert_eq!(t.thing_mask.iter().sum::<f32>(), 16.0);
        assert!(t.center[w + 1] < 0.01, "the small person has no peak");
        assert!(t.center[5 * w + 11] > 0.5, "the car has its peak");
        assert_eq!(t.semantic[w + 1], 11, "the small person keeps its class");
    }

    #[test]
    fn label_table_maps_car_and_unlabeled() {
        let t = train_id_table();
        assert_eq!(t[26], 13);
        assert_eq!(t[0], IGNORE);
        assert_eq!(t[7], 0);
    }
}
