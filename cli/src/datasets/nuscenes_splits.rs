//! The official nuScenes v1.0 scene splits (nuscenes-devkit `utils/splits.py`): the 150
//! validation scenes, as inclusive ranges of scene numbers, and the mini splits. The train
//! split is every `v1.0-trainval` scene not in val (700 of 850).

/// Validation scenes `scene-NNNN`, as inclusive ranges of `NNNN`.
const VAL_RANGES: &[(u16, u16)] = &[
    (3, 3),
    (12, 18),
    (35, 36),
    (38, 39),
    (92, 110),
    (221, 221),
    (268, 278),
    (329, 332),
    (344, 346),
    (519, 524),
    (552, 565),
    (625, 627),
    (629, 630),
    (632, 638),
    (770, 771),
    (775, 775),
    (777, 778),
    (780, 784),
    (794, 800),
    (802, 802),
    (904, 917),
    (919, 931),
    (962, 963),
    (966, 969),
    (971, 972),
    (1059, 1073),
];

/// `v1.0-mini`'s train scenes.
pub const MINI_TRAIN: [u16; 8] = [61, 553, 655, 757, 796, 1077, 1094, 1100];
/// `v1.0-mini`'s val scenes.
pub const MINI_VAL: [u16; 2] = [103, 916];

/// The scene name of a number: `scene-0003`.
pub fn scene_name(number: u16) -> String {
    format!("scene-{number:04}")
}

/// The 150 validation scene numbers, ascending.
pub fn val_scenes() -> Vec<u16> {
    VAL_RANGES.iter().flat_map(|&(a, b)| a..=b).collect()
}

/// Whether a scene name (`scene-NNNN`) is in the validation split.
pub fn is_val(name: &str) -> bool {
    name.strip_prefix("scene-")
        .and_then(|n| n.parse::<u16>().ok())
        .is_some_and(|n| VAL_RANGES.iter().any(|&(a, b)| (a..=b).contains(&n)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_val_split_has_its_150_scenes() {
        let val = val_scenes();
        assert_eq!(val.len(), 150);
        assert!(val.windows(2).all(|w| w[0] < w[1]));
        assert_eq!((val[0], val[149]), (3, 1073));
        assert!(is_val("scene-0003") && is_val("scene-1073") && is_val("scene-0916"));
        assert!(!is_val("scene-0001") && !is_val("scene-0061") && !is_val("scene-0628"));
        assert!(!is_val("scene-abc") && !is_val("0003"));
        assert_eq!(scene_name(3), "scene-0003");
        // mini_val is drawn from val; mini_train from both splits of trainval
        assert!(MINI_VAL.iter().all(|&n| is_val(&scene_name(n))));
    }
}
