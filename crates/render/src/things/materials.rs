//! Materials and palettes (linear RGB) of the things, and the surfaces that carry their labels:
//! a thing's surface carries its instance, a stuff surface none.

use super::*;

pub(super) const GLASS: Material = Material {
    albedo: [0.02, 0.03, 0.035],
    texture: Texture::Glass,
    emissive: 0.0,
};
pub(super) const RUBBER: Material = Material::plain([0.015, 0.015, 0.015]);
pub(super) const DARK_METAL: Material = Material {
    albedo: [0.04, 0.04, 0.045],
    texture: Texture::Grain,
    emissive: 0.0,
};
pub(super) const POLE_METAL: Material = Material {
    albedo: [0.16, 0.16, 0.17],
    texture: Texture::Grain,
    emissive: 0.0,
};

pub(super) const VEHICLE_LAMP_GLOW: f32 = 0.9;
pub(super) const HEADLIGHT_LIT: Rgb = [1.0, 0.95, 0.8];
pub(super) const HEADLIGHT_DARK: Rgb = [0.45, 0.45, 0.42];
pub(super) const TAIL_LIT: Rgb = [1.0, 0.04, 0.02];
pub(super) const TAIL_DARK: Rgb = [0.25, 0.02, 0.015];

pub(super) const CAR_PAINT: [Rgb; 10] = [
    [0.80, 0.80, 0.78],  // white
    [0.45, 0.46, 0.48],  // silver
    [0.03, 0.03, 0.035], // black
    [0.14, 0.14, 0.15],  // dark grey
    [0.02, 0.05, 0.20],  // dark blue
    [0.05, 0.18, 0.50],  // blue
    [0.45, 0.02, 0.02],  // red
    [0.04, 0.12, 0.06],  // green
    [0.50, 0.40, 0.25],  // beige
    [0.60, 0.28, 0.02],  // orange
];
pub(super) const TRUCK_CAB: [Rgb; 5] = [
    [0.78, 0.78, 0.76],
    [0.45, 0.03, 0.02],
    [0.04, 0.12, 0.40],
    [0.12, 0.12, 0.13],
    [0.70, 0.50, 0.02],
];
pub(super) const TRUCK_CARGO: [Rgb; 5] = [
    [0.75, 0.75, 0.73],
    [0.45, 0.45, 0.44],
    [0.10, 0.20, 0.45],
    [0.65, 0.48, 0.05],
    [0.05, 0.20, 0.08],
];
pub(super) const BUS_PAINT: [Rgb; 5] = [
    [0.55, 0.02, 0.02],
    [0.70, 0.50, 0.02],
    [0.75, 0.75, 0.72],
    [0.05, 0.25, 0.10],
    [0.05, 0.15, 0.45],
];
pub(super) const TWO_WHEELER_PAINT: [Rgb; 7] = [
    [0.03, 0.03, 0.03],
    [0.45, 0.02, 0.02],
    [0.04, 0.12, 0.45],
    [0.45, 0.46, 0.48],
    [0.05, 0.25, 0.06],
    [0.75, 0.75, 0.73],
    [0.60, 0.28, 0.02],
];

pub(super) const CLOTHES_TOP: [Rgb; 10] = [
    [0.02, 0.02, 0.025], // black
    [0.60, 0.60, 0.60],  // white
    [0.02, 0.05, 0.20],  // navy
    [0.35, 0.02, 0.03],  // maroon
    [0.03, 0.10, 0.04],  // dark green
    [0.15, 0.15, 0.15],  // grey
    [0.60, 0.35, 0.05],  // mustard
    [0.08, 0.20, 0.45],  // blue
    [0.45, 0.12, 0.20],  // pink
    [0.25, 0.15, 0.08],  // brown
];
pub(super) const CLOTHES_BOTTOM: [Rgb; 6] = [
    [0.02, 0.03, 0.08], // dark denim
    [0.06, 0.10, 0.22], // denim
    [0.02, 0.02, 0.02], // black
    [0.20, 0.17, 0.12], // khaki
    [0.12, 0.12, 0.12], // grey
    [0.30, 0.25, 0.18], // beige
];
pub(super) const SKIN: [Rgb; 5] = [
    [0.75, 0.45, 0.32],
    [0.55, 0.32, 0.20],
    [0.42, 0.24, 0.14],
    [0.25, 0.13, 0.07],
    [0.12, 0.06, 0.035],
];
pub(super) const HAIR: [Rgb; 5] = [
    [0.01, 0.008, 0.006],
    [0.04, 0.02, 0.01],
    [0.10, 0.05, 0.02],
    [0.45, 0.32, 0.15],
    [0.35, 0.35, 0.33],
];
pub(super) const HELMET: [Rgb; 5] = [
    [0.02, 0.02, 0.02],
    [0.75, 0.75, 0.75],
    [0.45, 0.02, 0.02],
    [0.04, 0.12, 0.45],
    [0.45, 0.46, 0.48],
];

pub(super) const BUILDING_WALLS: [Rgb; 8] = [
    [0.26, 0.07, 0.04], // brick
    [0.38, 0.14, 0.08], // light brick
    [0.62, 0.55, 0.40], // cream plaster
    [0.45, 0.50, 0.55], // grey-blue plaster
    [0.33, 0.33, 0.31], // concrete
    [0.48, 0.47, 0.44], // light concrete
    [0.06, 0.06, 0.07], // dark cladding
    [0.10, 0.07, 0.05], // dark brown
];
/// Flat roofs are tar and gravel, darker than the walls.
pub(super) const ROOF_SHADE: f32 = 0.6;
pub(super) const WALLS: [Rgb; 4] = [
    [0.33, 0.33, 0.31],
    [0.26, 0.07, 0.04],
    [0.62, 0.55, 0.40],
    [0.15, 0.14, 0.13],
];
pub(super) const FENCE_METAL: [Rgb; 4] = [
    [0.02, 0.06, 0.03],
    [0.02, 0.02, 0.02],
    [0.20, 0.20, 0.21],
    [0.60, 0.60, 0.58],
];
pub(super) const SIGN_PANEL: [Rgb; 3] =
    [[0.55, 0.02, 0.02], [0.02, 0.08, 0.45], [0.75, 0.75, 0.75]];
pub(super) const BOLLARD: [Rgb; 3] = [[0.08, 0.08, 0.08], [0.02, 0.02, 0.02], [0.30, 0.30, 0.31]];
pub(super) const BOLLARD_BAND: Rgb = [0.70, 0.70, 0.70];
pub(super) const BARK: Rgb = [0.12, 0.07, 0.04];
pub(super) const FOLIAGE: [Rgb; 4] = [
    [0.04, 0.12, 0.02],
    [0.06, 0.16, 0.03],
    [0.03, 0.09, 0.03],
    [0.10, 0.16, 0.02],
];
pub(super) const BENCH_WOOD: [Rgb; 3] =
    [[0.22, 0.10, 0.04], [0.03, 0.10, 0.04], [0.30, 0.18, 0.08]];

/// Salts that make a thing's colours independent of each other although all come from one
/// `style` number (a red shirt must not always come with black trousers).
pub(super) const SALT_TOP: u32 = 1;
pub(super) const SALT_BOTTOM: u32 = 2;
pub(super) const SALT_SKIN: u32 = 3;
pub(super) const SALT_HAIR: u32 = 4;
pub(super) const SALT_CARGO: u32 = 5;
pub(super) const SALT_WALL: u32 = 6;

/// The thing's main colour: consecutive styles get different colours.
pub(super) fn palette<T: Copy>(options: &[T], style: u32) -> T {
    options[style as usize % options.len()]
}

/// A secondary colour, decorrelated from the main one by hashing the style with a salt.
pub(super) fn pick<T: Copy>(options: &[T], style: u32, salt: u32) -> T {
    let mut h = style.wrapping_mul(0x9E37_79B9) ^ salt.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    options[h as usize % options.len()]
}

pub(super) fn paint(albedo: Rgb) -> Material {
    Material {
        albedo,
        texture: Texture::Grain,
        emissive: 0.0,
    }
}

pub(super) fn lamp(lit: bool, lit_albedo: Rgb, dark_albedo: Rgb, glow: f32) -> Material {
    if lit {
        Material {
            albedo: lit_albedo,
            texture: Texture::Plain,
            emissive: glow,
        }
    } else {
        Material::plain(dark_albedo)
    }
}

pub(super) fn thing_surface(mesh: &mut Mesh, label: u8, instance: u32, material: Material) -> u32 {
    mesh.add_surface(Surface {
        label,
        instance: Some(instance),
        material,
    })
}

pub(super) fn stuff_surface(mesh: &mut Mesh, label: u8, material: Material) -> u32 {
    mesh.add_surface(Surface {
        label,
        instance: None,
        material,
    })
}
