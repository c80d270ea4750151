//! The Cityscapes label set (cityscapesScripts `labels.py`): label ids 0-33, train ids 0-18
//! (255 = ignored), categories, which classes have instances, and the colour palette.
//!
//! Instance images use the Cityscapes encoding: `label_id * 1000 + k` for the k-th instance
//! of a thing class, the plain label id for stuff (and for a thing region without instances,
//! which evaluation treats as crowd).

/// One row of the Cityscapes label table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Label {
    pub name: &'static str,
    pub id: u8,
    /// 0-18 for the 19 evaluated classes, 255 for ignored ones.
    pub train_id: u8,
    pub category: &'static str,
    pub has_instances: bool,
    pub ignore_in_eval: bool,
    pub color: [u8; 3],
}

const fn l(
    name: &'static str,
    id: u8,
    train_id: u8,
    category: &'static str,
    has_instances: bool,
    ignore_in_eval: bool,
    color: [u8; 3],
) -> Label {
    Label {
        name,
        id,
        train_id,
        category,
        has_instances,
        ignore_in_eval,
        color,
    }
}

/// Indexed by label id.
pub const LABELS: [Label; 34] = [
    l("unlabeled", 0, 255, "void", false, true, [0, 0, 0]),
    l("ego vehicle", 1, 255, "void", false, true, [0, 0, 0]),
    l(
        "rectification border",
        2,
        255,
        "void",
        false,
        true,
        [0, 0, 0],
    ),
    l("out of roi", 3, 255, "void", false, true, [0, 0, 0]),
    l("static", 4, 255, "void", false, true, [0, 0, 0]),
    l("dynamic", 5, 255, "void", false, true, [111, 74, 0]),
    l("ground", 6, 255, "void", false, true, [81, 0, 81]),
    l("road", 7, 0, "flat", false, false, [128, 64, 128]),
    l("sidewalk", 8, 1, "flat", false, false, [244, 35, 232]),
    l("parking", 9, 255, "flat", false, true, [250, 170, 160]),
    l("rail track", 10, 255, "flat", false, true, [230, 150, 140]),
    l(
        "building",
        11,
        2,
        "construction",
        false,
        false,
        [70, 70, 70],
    ),
    l("wall", 12, 3, "construction", false, false, [102, 102, 156]),
    l(
        "fence",
        13,
        4,
        "construction",
        false,
        false,
        [190, 153, 153],
    ),
    l(
        "guard rail",
        14,
        255,
        "construction",
        false,
        true,
        [180, 165, 180],
    ),
    l(
        "bridge",
        15,
        255,
        "construction",
        false,
        true,
        [150, 100, 100],
    ),
    l(
        "tunnel",
        16,
        255,
        "construction",
        false,
        true,
        [150, 120, 90],
    ),
    l("pole", 17, 5, "object", false, false, [153, 153, 153]),
    l("polegroup", 18, 255, "object", false, true, [153, 153, 153]),
    l(
        "traffic light",
        19,
        6,
        "object",
        false,
        false,
        [250, 170, 30],
    ),
    l("traffic sign", 20, 7, "object", false, false, [220, 220, 0]),
    l("vegetation", 21, 8, "nature", false, false, [107, 142, 35]),
    l("terrain", 22, 9, "nature", false, false, [152, 251, 152]),
    l("sky", 23, 10, "sky", false, false, [70, 130, 180]),
    l("person", 24, 11, "human", true, false, [220, 20, 60]),
    l("rider", 25, 12, "human", true, false, [255, 0, 0]),
    l("car", 26, 13, "vehicle", true, false, [0, 0, 142]),
    l("truck", 27, 14, "vehicle", true, false, [0, 0, 70]),
    l("bus", 28, 15, "vehicle", true, false, [0, 60, 100]),
    l("caravan", 29, 255, "vehicle", true, true, [0, 0, 90]),
    l("trailer", 30, 255, "vehicle", true, true, [0, 0, 110]),
    l("train", 31, 16, "vehicle", true, false, [0, 80, 100]),
    l("motorcycle", 32, 17, "vehicle", true, false, [0, 0, 230]),
    l("bicycle", 33, 18, "vehicle", true, false, [119, 11, 32]),
];

/// Label ids of the classes wayguard's world contains.
pub mod id {
    pub const UNLABELED: u8 = 0;
    /// Cityscapes "static", void (no train id, ignored in evaluation): street furniture, here
    /// benches.
    pub const STATIC: u8 = 4;
    pub const ROAD: u8 = 7;
    pub const SIDEWALK: u8 = 8;
    pub const PARKING: u8 = 9;
    pub const BUILDING: u8 = 11;
    pub const WALL: u8 = 12;
    pub const FENCE: u8 = 13;
    pub const POLE: u8 = 17;
    pub const TRAFFIC_LIGHT: u8 = 19;
    pub const TRAFFIC_SIGN: u8 = 20;
    pub const VEGETATION: u8 = 21;
    pub const TERRAIN: u8 = 22;
    pub const SKY: u8 = 23;
    pub const PERSON: u8 = 24;
    pub const RIDER: u8 = 25;
    pub const CAR: u8 = 26;
    pub const TRUCK: u8 = 27;
    pub const BUS: u8 = 28;
    pub const MOTORCYCLE: u8 = 32;
    pub const BICYCLE: u8 = 33;
}

/// The label with this id, if it is one.
pub fn label(id: u8) -> Option<&'static Label> {
    LABELS.get(id as usize)
}

/// Train id of a label id (255 for ignored and unknown ids).
pub fn train_id(id: u8) -> u8 {
    label(id).map_or(255, |l| l.train_id)
}

/// Cityscapes instance-image value: `id * 1000 + k` for things with an instance number `k`
/// (k >= 0 counts from 0), the plain label id otherwise.
pub fn instance_value(id: u8, instance: Option<u32>) -> u32 {
    match (label(id), instance) {
        (Some(l), Some(k)) if l.has_instances => id as u32 * 1000 + k,
        _ => id as u32,
    }
}

/// The label id encoded in a Cityscapes instance-image value.
pub fn label_of_instance_value(v: u32) -> u32 {
    if v >= 1000 { v / 1000 } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_indexed_by_id_and_has_the_19_train_classes() {
        for (i, l) in LABELS.iter().enumerate() {
            assert_eq!(l.id as usize, i);
            assert_eq!(l.train_id == 255, l.ignore_in_eval, "{}", l.name);
        }
        let mut train: Vec<u8> = LABELS
            .iter()
            .map(|l| l.train_id)
            .filter(|&t| t != 255)
            .collect();
        train.sort();
        assert_eq!(train, (0..19).collect::<Vec<u8>>());
        assert_eq!(train_id(id::CAR), 13);
        assert_eq!(train_id(id::PARKING), 255);
        assert_eq!(train_id(200), 255);
    }

    #[test]
    fn instance_encoding_round_trips() {
        assert_eq!(instance_value(id::CAR, Some(3)), 26003);
        assert_eq!(instance_value(id::ROAD, Some(3)), 7);
        assert_eq!(instance_value(id::PERSON, None), 24);
        assert_eq!(label_of_instance_value(26003), 26);
        assert_eq!(label_of_instance_value(7), 7);
    }
}
