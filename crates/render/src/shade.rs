//! Shading: materials with procedural textures from world coordinates, sun light with cast
//! shadows, sky light, street lights and vehicle lamps at night, wet roads, distance haze and
//! fog, rain streaks, exposure and sensor noise, all drawn per episode from a seed (domain
//! randomisation).
//!
//! [`Appearance`] is an episode's look. A frame shades through a [`Shader`], which adds what
//! changes from frame to frame: the sun's shadow map, the point lights near the camera, and a
//! frame number that moves sensor noise and rain streaks. `Appearance`'s own `sky`, `ground`,
//! `surface` and `finish` shade as a frame without shadows or point lights.

use super::mesh::{Surface, Texture, Triangle};
use super::shadow::{ShadowMap, sun_casts_shadows};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::LazyLock;
use wayguard_core::camera::Camera;
use wayguard_core::math::{PI, Vec2, Vec3, cos, exp, sin};
use wayguard_sim::town::{Ground, ObstacleKind, Shape, Town};
use wayguard_sim::traffic::VehicleKind;

/// When an episode takes place.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeOfDay {
    /// Sun 20-70 degrees up.
    Day,
    /// Sun 8-20 degrees up, warm light, long shadows.
    Dusk,
    /// Sun down: dim sky light, street lights and vehicle lamps.
    Night,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weather {
    Clear,
    /// Clouds flatten the light and grey the sky.
    Overcast,
    /// Overcast, darker, wet roads with a sheen and puddles, rain streaks on the image.
    Rain,
    /// Dense haze: visibility 40-150 m.
    Fog,
}

/// The conditions an episode was drawn with, as the dataset records them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conditions {
    pub time_of_day: TimeOfDay,
    pub weather: Weather,
    /// Sun elevation above the horizon, degrees; negative at night (the sun is down).
    pub sun_elevation_deg: f64,
    /// Sun azimuth, degrees counter-clockwise from east (+x).
    pub sun_azimuth_deg: f64,
    /// 0 clear sky to 1 fully overcast.
    pub cloud_cover: f32,
    /// Meteorological visibility: the distance at which haze leaves 2 % contrast, metres.
    pub visibility_m: f64,
    /// Strength of the directional sun light (0 at night).
    pub sun_intensity: f32,
    /// Strength of the sky's ambient light.
    pub ambient: f32,
    /// How wet the ground is, 0 dry to 1 soaked.
    pub wetness: f32,
    /// Rain streaks drawn over the image.
    pub rain_streaks: bool,
    /// Street lights, lit windows and vehicle lamps on.
    pub lamps_on: bool,
    /// Camera exposure gain.
    pub exposure: f32,
    /// Standard deviation of sensor noise, in 8-bit steps.
    pub noise: f32,
}

/// A light near the ground: a street light's lamp or a vehicle's headlight. Its light falls
/// off with the squared distance and fades smoothly to nothing at `range_m`; it casts no
/// shadows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointLight {
    pub position: Vec3,
    /// Linear RGB, about [0, 1].
    pub color: [f32; 3],
    /// Light at 1 m, in the units of the sun's intensity.
    pub intensity: f32,
    pub range_m: f32,
    /// Unit axis of a spot light; zero for a light shining all round.
    pub direction: Vec3,
    /// Cosine of a spot's half angle.
    pub cone_cos: f32,
}

const STREET_LAMP_COLOR: [f32; 3] = [1.0, 0.82, 0.58];
const STREET_LAMP_INTENSITY: f32 = 14.0;
const STREET_LAMP_RANGE_M: f32 = 18.0;
const HEADLIGHT_COLOR: [f32; 3] = [1.0, 0.96, 0.86];
const HEADLIGHT_INTENSITY: f32 = 25.0;
const HEADLIGHT_RANGE_M: f32 = 30.0;
/// The light sits just under the lamp box that `things::street_light` draws.
const STREET_LAMP_ALONG_ARM_M: f64 = super::things::STREET_LAMP_ALONG_ARM_M;
const STREET_LAMP_BELOW_TOP_M: f64 = super::things::STREET_LAMP_BOTTOM_BELOW_TOP_M + 0.05;

impl PointLight {
    /// A light shining all round.
    pub fn omni(position: Vec3, color: [f32; 3], intensity: f32, range_m: f32) -> Self {
        Self {
            position,
            color,
            intensity,
            range_m,
            direction: Vec3::default(),
            cone_cos: -1.0,
        }
    }

    /// A street light's lamp at `position`, shining down (fading out 75 degrees off the
    /// vertical: nothing above the lamp is lit).
    pub fn street_lamp(position: Vec3) -> Self {
        Self {
            direction: Vec3::new(0.0, 0.0, -1.0),
            cone_cos: 0.26,
            ..Self::omni(
                position,
                STREET_LAMP_COLOR,
                STREET_LAMP_INTENSITY,
                STREET_LAMP_RANGE_M,
            )
        }
    }

    /// A headlight at `position` shining along `direction` (a 30 degree half-angle cone).
    pub fn headlight(position: Vec3, direction: Vec3) -> Self {
        Self {
            position,
            color: HEADLIGHT_COLOR,
            intensity: HEADLIGHT_INTENSITY,
            range_m: HEADLIGHT_RANGE_M,
            direction: direction.normalized(),
            cone_cos: 0.866,
        }
    }
}

/// The lamps of the town's street lights (where `things::street_light` hangs them).
pub fn street_lamps(town: &Town) -> Vec<PointLight> {
    town.obstacles
        .iter()
        .filter(|o| o.kind == ObstacleKind::StreetLight)
        .map(|o| {
            let center = match o.shape {
                Shape::Disc { center, .. } => center,
                Shape::Box(b) => b.center,
            };
            let z = super::base_z(town, center) + o.height - STREET_LAMP_BELOW_TOP_M;
            PointLight::street_lamp(Vec3::from_xy(
                center + Vec2::new(STREET_LAMP_ALONG_ARM_M, 0.0),
                z,
            ))
        })
        .collect()
}

/// Appends the headlights of a vehicle of `kind` at `pos` facing `heading` (two for cars,
/// trucks and buses, one for motorcycles and bicycles, the bicycle's weaker).
pub fn vehicle_lamps(out: &mut Vec<PointLight>, kind: VehicleKind, pos: Vec2, heading: f64) {
    let (length, width, _) = kind.dimensions();
    let fwd = Vec2::from_angle(heading);
    let left = fwd.perp();
    let front = pos + fwd * (length / 2.0 + 0.05);
    let dir = Vec3::new(fwd.x, fwd.y, -0.08);
    match kind {
        VehicleKind::Car | VehicleKind::Truck | VehicleKind::Bus => {
            let z = if kind == VehicleKind::Car { 0.7 } else { 0.9 };
            let side = width / 2.0 - 0.35;
            for s in [-1.0, 1.0] {
                let p = front + left * (s * side);
                out.push(PointLight::headlight(Vec3::from_xy(p, z), dir));
            }
        }
        VehicleKind::Motorcycle => out.push(PointLight::headlight(Vec3::from_xy(front, 1.0), dir)),
        VehicleKind::Bicycle => {
            let mut l = PointLight::headlight(Vec3::from_xy(front, 0.9), dir);
            l.intensity *= 0.15;
            l.range_m = 15.0;
            out.push(l);
        }
    }
}

/// Screen-space rain streaks: thin bright lines slanted by the wind, in columns of the
/// sheared image, at most one streak per column segment. Lengths are in pixels of a
/// 130-row image and scale with the image's height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rain {
    /// Horizontal pixels per row.
    pub slant: f32,
    pub column_px: f32,
    pub segment_px: f32,
    pub length_px: (f32, f32),
    /// Share of column segments holding a streak.
    pub density: f32,
    /// Opacity at a streak's core.
    pub alpha: f32,
    pub color: [f32; 3],
    pub seed: u64,
}

/// The look of an episode: sun, sky, weather, lamps, camera response.
#[derive(Clone, Debug, PartialEq)]
pub struct Appearance {
    pub conditions: Conditions,
    /// Unit vector towards the sun (below the horizon at night).
    pub sun: Vec3,
    pub sun_intensity: f32,
    pub sun_color: [f32; 3],
    pub ambient: f32,
    pub ambient_color: [f32; 3],
    pub sky_zenith: [f32; 3],
    /// The horizon's colour away from the sun.
    pub sky_horizon: [f32; 3],
    /// The horizon's colour towards the sun (warm at dusk).
    pub sky_horizon_sun: [f32; 3],
    /// Brightness of the glow around the sun in the sky.
    pub sun_glow: f32,
    /// What haze and fog fade to.
    pub haze_color: [f32; 3],
    /// Meteorological visibility, metres (see [`Conditions::visibility_m`]).
    pub visibility_m: f64,
    pub exposure: f32,
    /// Standard deviation of sensor noise, in 8-bit steps.
    pub noise: f32,
    pub wetness: f32,
    pub rain: Option<Rain>,
    noise_seed: u64,
    /// Sun colour times intensity; ambient colour times level.
    sun_light: [f32; 3],
    sky_light: [f32; 3],
    /// Haze extinction per metre: ln(50) / visibility.
    extinction: f64,
}

/// ln(50): the optical depth at which 2 % contrast is left (Koschmieder's visibility).
const VISIBILITY_OPTICAL_DEPTH: f64 = 3.912;

impl Appearance {
    /// An episode's look drawn from `seed`: time of day (day 60 %, dusk 25 %, night 15 %),
    /// weather (clear 50 %, overcast 25 %, rain 15 %, fog 10 %), the sun's azimuth and
    /// elevation, exposure and sensor noise. Every draw is made in the same order whatever
    /// the outcome, so each quantity depends on the seed alone.
    pub fn draw(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_0F11_6417);
        let mut u = || -> f64 { rng.random() };
        let (u_time, u_weather, u_az, u_el, u_cloud, u_vis) = (u(), u(), u(), u(), u(), u());
        let (u_wet, u_ambient, u_exposure, u_noise) = (u(), u(), u(), u());
        let (u_slant, u_column, u_density, u_alpha) = (u(), u(), u(), u());
        let seeds: (u64, u64) = (rng.random(), rng.random());

        let time_of_day = if u_time < 0.60 {
            TimeOfDay::Day
        } else if u_time < 0.85 {
            TimeOfDay::Dusk
        } else {
            TimeOfDay::Night
        };
        let weather = if u_weather < 0.50 {
            Weather::Clear
        } else if u_weather < 0.75 {
            Weather::Overcast
        } else if u_weather < 0.90 {
            Weather::Rain
        } else {
            Weather::Fog
        };
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let az = u_az * 2.0 * PI;
        let el_deg = match time_of_day {
            TimeOfDay::Day => lerp(20.0, 70.0, u_el),
            TimeOfDay::Dusk => lerp(8.0, 20.0, u_el),
            TimeOfDay::Night => lerp(-30.0, -8.0, u_el),
        };
        let el = el_deg.to_radians();
        let sun = Vec3::new(cos(el) * cos(az), cos(el) * sin(az), sin(el));
        let cloud = match weather {
            Weather::Clear => lerp(0.0, 0.25, u_cloud),
            Weather::Overcast => lerp(0.65, 1.0, u_cloud),
            Weather::Rain => lerp(0.85, 1.0, u_cloud),
            Weather::Fog => lerp(0.5, 0.9, u_cloud),
        } as f32;
        let visibility_m = match weather {
            Weather::Clear => lerp(1000.0, 6000.0, u_vis),
            Weather::Overcast => lerp(800.0, 3000.0, u_vis),
            Weather::Rain => lerp(400.0, 1500.0, u_vis),
            Weather::Fog => lerp(40.0, 150.0, u_vis),
        };
        let rain = weather == Weather::Rain;
        let fog = weather == Weather::Fog;

        // Light: the sun, dimmed by clouds and fog; the sky's light, stronger under clouds.
        let (sun_color, mut sun_intensity, amb_color, mut ambient, exposure_base, noise_gain) =
            match time_of_day {
                TimeOfDay::Day => (
                    [1.0, 0.96, 0.9],
                    1.0f32,
                    [0.85, 0.92, 1.08],
                    0.25f32,
                    1.0f32,
                    1.0f32,
                ),
                TimeOfDay::Dusk => ([1.0, 0.6, 0.32], 0.8, [0.75, 0.75, 0.98], 0.16, 1.25, 1.3),
                TimeOfDay::Night => (
                    [0.0; 3],
                    0.0,
                    [0.55, 0.65, 1.0],
                    lerp(0.05, 0.1, u_ambient) as f32,
                    1.5,
                    2.0,
                ),
            };
        sun_intensity *= 1.0 - 0.85 * cloud;
        if fog {
            sun_intensity *= 0.5;
        }
        if time_of_day != TimeOfDay::Night {
            ambient *= 1.0 + 0.9 * cloud;
        } else {
            ambient *= 1.0 + 0.2 * cloud; // Clouds reflect the town's light.
        }
        if rain {
            ambient *= 0.75;
            sun_intensity *= 0.75;
        }
        if time_of_day == TimeOfDay::Night {
            ambient = ambient.clamp(0.05, 0.1);
        }

        // Sky: blue to the zenith by day, warm towards the sun at dusk, near black at night;
        // clouds grey it, fog hides it.
        let (zenith, horizon, horizon_sun, grey, glow) = match time_of_day {
            TimeOfDay::Day => (
                [0.25, 0.45, 0.85],
                [0.70, 0.80, 0.95],
                [0.82, 0.86, 0.95],
                [0.58, 0.60, 0.63],
                0.35f32,
            ),
            TimeOfDay::Dusk => (
                [0.14, 0.2, 0.45],
                [0.55, 0.5, 0.58],
                [1.0, 0.56, 0.26],
                [0.36, 0.33, 0.34],
                0.8,
            ),
            TimeOfDay::Night => (
                [0.004, 0.006, 0.015],
                [0.02, 0.022, 0.032],
                [0.02, 0.022, 0.032],
                [0.035, 0.03, 0.028],
                0.0,
            ),
        };
        let grey = if rain { scale(grey, 0.8) } else { grey };
        let sky_zenith = lerp3(zenith, scale(grey, 0.92), cloud);
        let sky_horizon = lerp3(horizon, grey, cloud);
        let sky_horizon_sun = lerp3(horizon_sun, grey, cloud);
        let fog_color = lerp3(sky_horizon, sky_horizon_sun, 0.3);
        let haze_color = fog_color;
        let (sky_zenith, sky_horizon, sky_horizon_sun) = if fog {
            (scale(fog_color, 1.05), fog_color, fog_color)
        } else {
            (sky_zenith, sky_horizon, sky_horizon_sun)
        };
        let sun_glow = if fog { 0.0 } else { glow * (1.0 - cloud) };

        let wetness = match weather {
            Weather::Rain => lerp(0.6, 1.0, u_wet) as f32,
            Weather::Fog => lerp(0.0, 0.3, u_wet) as f32,
            _ => 0.0,
        };
        let exposure = exposure_base * lerp(0.8, 1.2, u_exposure) as f32;
        let noise = noise_gain * lerp(0.5, 3.0, u_noise) as f32;
        let brightness = match time_of_day {
            TimeOfDay::Day => 1.0,
            TimeOfDay::Dusk => 0.6,
            TimeOfDay::Night => 0.25,
        };
        let rain_streaks = rain.then(|| Rain {
            slant: lerp(-0.3, 0.3, u_slant) as f32,
            column_px: lerp(4.0, 7.0, u_column) as f32,
            segment_px: 48.0,
            length_px: (10.0, 30.0),
            density: lerp(0.25, 0.55, u_density) as f32,
            alpha: lerp(0.18, 0.35, u_alpha) as f32,
            color: haze_color.map(|c| (c * 1.2 + 0.3 * brightness).min(1.0)),
            seed: seeds.1,
        });
        let lamps_on = time_of_day == TimeOfDay::Night;
        let conditions = Conditions {
            time_of_day,
            weather,
            sun_elevation_deg: el_deg,
            sun_azimuth_deg: az.to_degrees(),
            cloud_cover: cloud,
            visibility_m,
            sun_intensity,
            ambient,
            wetness,
            rain_streaks: rain,
            lamps_on,
            exposure,
            noise,
        };
        Self {
            conditions,
            sun,
            sun_intensity,
            sun_color,
            ambient,
            ambient_color: amb_color,
            sky_zenith,
            sky_horizon,
            sky_horizon_sun,
            sun_glow,
            haze_color,
            visibility_m,
            exposure,
            noise,
            wetness,
            rain: rain_streaks,
            noise_seed: seeds.0,
            sun_light: scale(sun_color, sun_intensity),
            sky_light: scale(amb_color, ambient),
            extinction: VISIBILITY_OPTICAL_DEPTH / visibility_m,
        }
    }

    /// Street lights, lit windows and vehicle lamps are on (at night).
    pub fn lamps_on(&self) -> bool {
        self.conditions.lamps_on
    }

    /// The sun is up enough to light and cast shadows: build a shadow map.
    pub fn casts_shadows(&self) -> bool {
        self.sun_intensity > 0.0 && sun_casts_shadows(self.sun)
    }

    /// A frame's shader: `shadow` is the frame's sun shadow map (see
    /// [`super::shadow::ShadowCache::frame_map`]), `lights` the point lights that may be
    /// lit (used only while [`Self::lamps_on`]; those out of reach of `cam` are dropped),
    /// `frame` any number that differs between frames (it moves noise and rain streaks).
    pub fn shader<'a>(
        &'a self,
        shadow: Option<&'a ShadowMap>,
        lights: &[PointLight],
        cam: &Camera,
        frame: u64,
    ) -> Shader<'a> {
        let lights = if self.lamps_on() {
            LightGrid::new(
                lights,
                cam.pose.position.xy(),
                Vec2::new(cam.forward.x, cam.forward.y),
            )
        } else {
            LightGrid::default()
        };
        let salt = frame.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let (width, height) = (cam.intrinsics.width, cam.intrinsics.height);
        let streaks = self
            .rain
            .map(|r| StreakLayout::new(&r, height as f32 / 130.0, salt));
        let streak_mask = streaks
            .as_ref()
            .map_or(Vec::new(), |s| s.mask(width, height));
        Shader {
            app: self,
            shadow: if self.casts_shadows() { shadow } else { None },
            lights,
            noise_key: fold(self.noise_seed ^ salt),
            streaks,
            streak_mask,
            width,
            last_normal: Default::default(),
        }
    }

    /// A shader without shadows or point lights, for frame 0 of a 130-row image.
    fn plain(&self) -> Shader<'_> {
        Shader {
            app: self,
            shadow: None,
            lights: LightGrid::default(),
            noise_key: fold(self.noise_seed),
            streaks: self.rain.map(|r| StreakLayout::new(&r, 1.0, 0)),
            streak_mask: Vec::new(),
            width: 0,
            last_normal: Default::default(),
        }
    }

    /// Sky colour along `ray`.
    pub fn sky(&self, ray: Vec3) -> [f32; 3] {
        let n = ray.norm();
        let up = (ray.z / n).clamp(0.0, 1.0) as f32;
        let towards = (ray.dot(self.sun) / n) as f32;
        let t = 0.5 + 0.5 * towards;
        let horizon = lerp3(self.sky_horizon, self.sky_horizon_sun, t * t);
        let c = lerp3(horizon, self.sky_zenith, up.sqrt());
        if self.sun_glow > 0.0 && towards > 0.0 {
            let s2 = towards * towards;
            let s8 = s2 * s2 * s2 * s2;
            let mut g = self.sun_glow * s8 * s8;
            if towards > 0.9997 {
                g += 4.0; // The sun's disc.
            }
            [0, 1, 2].map(|i| c[i] + self.sun_color[i] * g)
        } else {
            c
        }
    }

    /// Colour of the ground at `p` (on a curb face when `curb`), without cast shadows or
    /// point lights.
    pub fn ground(
        &self,
        g: Ground,
        curb: bool,
        painted: bool,
        p: Vec3,
        ray: Vec3,
        depth: f64,
    ) -> [f32; 3] {
        self.plain().ground(g, curb, painted, p, ray, depth)
    }

    /// Colour of a mesh surface at `p`, without cast shadows or point lights.
    pub fn surface(&self, s: &Surface, t: &Triangle, p: Vec3, ray: Vec3, depth: f64) -> [f32; 3] {
        self.plain().surface(s, t, p, ray, depth)
    }

    /// Rain streaks, exposure, sensor noise and quantisation of a linear colour (frame 0,
    /// streaks sized for a 130-row image).
    pub fn finish(&self, c: [f32; 3], i: usize, j: usize) -> [u8; 3] {
        self.plain().finish(c, i, j)
    }

    #[inline]
    fn haze(&self, c: [f32; 3], depth: f64) -> [f32; 3] {
        let keep = transmittance((depth * self.extinction) as f32);
        let h = self.haze_color;
        [0, 1, 2].map(|i| h[i] + (c[i] - h[i]) * keep)
    }
}

/// One frame's shading: the episode's [`Appearance`] with the frame's shadow map, nearby
/// point lights and frame number. Built by [`Appearance::shader`].
pub struct Shader<'a> {
    app: &'a Appearance,
    shadow: Option<&'a ShadowMap>,
    lights: LightGrid,
    noise_key: u32,
    /// Rain streaks: the frame's layout, and the opacity of each of its pixels when the
    /// image size is known.
    streaks: Option<StreakLayout>,
    streak_mask: Vec<f32>,
    width: usize,
    /// The last triangle shaded (by address) and its unit normal.
    last_normal: std::cell::Cell<(usize, Vec3)>,
}

const UP: Vec3 = Vec3 {
    x: 0.0,
    y: 0.0,
    z: 1.0,
};

impl Shader<'_> {
    pub fn appearance(&self) -> &Appearance {
        self.app
    }

    pub fn sky(&self, ray: Vec3) -> [f32; 3] {
        self.app.sky(ray)
    }

    /// Light arriving at `p` on a surface with unit `normal`: sun (through the shadow map),
    /// sky, point lights.
    fn irradiance(&self, p: Vec3, normal: Vec3) -> [f32; 3] {
        let a = self.app;
        let sky = 0.75 + 0.25 * normal.z.max(0.0) as f32;
        let mut light = scale(a.sky_light, sky);
        if a.sun_intensity > 0.0 {
            let facing = normal.dot(a.sun);
            if facing > 0.0 {
                let seen = self.shadow.map_or(1.0, |m| m.light(p, normal));
                let k = facing as f32 * seen;
                light = [0, 1, 2].map(|i| light[i] + a.sun_light[i] * k);
            }
        }
        self.lights.diffuse(p, normal, &mut light);
        light
    }

    fn lit(&self, albedo: [f32; 3], p: Vec3, normal: Vec3, emissive: f32) -> [f32; 3] {
        let light = self.irradiance(p, normal);
        [0, 1, 2].map(|i| albedo[i] * light[i] + emissive * albedo[i].max(0.3) * 1.5)
    }

    /// Colour of the ground at `p` (on a curb face when `curb`).
    pub fn ground(
        &self,
        g: Ground,
        curb: bool,
        painted: bool,
        p: Vec3,
        ray: Vec3,
        depth: f64,
    ) -> [f32; 3] {
        let a = self.app;
        let grain = value_noise(p.x * 6.0, p.y * 6.0);
        let coarse = value_noise(p.x * 0.3 + 17.0, p.y * 0.3);
        if curb {
            let normal = Vec3::new(-ray.x, -ray.y, 0.0).normalized();
            let c = self.lit([0.55, 0.55, 0.53], p, normal, 0.0);
            return a.haze(c, depth);
        }
        let albedo = match g {
            Ground::Road | Ground::Crossing => {
                if painted {
                    [0.85, 0.85, 0.82]
                } else {
                    scale([0.16, 0.16, 0.17], 0.8 + 0.3 * grain + 0.15 * coarse)
                }
            }
            Ground::Parking => scale([0.22, 0.22, 0.23], 0.8 + 0.3 * grain),
            Ground::Sidewalk => {
                // Paving slabs of 0.5 m with darker joints.
                let joint = frac(p.x * 2.0) < 0.06 || frac(p.y * 2.0) < 0.06;
                scale(
                    [0.58, 0.56, 0.52],
                    if joint { 0.7 } else { 0.9 + 0.15 * grain },
                )
            }
            Ground::Terrain => scale([0.22, 0.42, 0.14], 0.7 + 0.5 * grain + 0.2 * coarse),
            Ground::Building => [0.35, 0.33, 0.30],
        };
        if a.wetness <= 0.0 {
            return a.haze(self.lit(albedo, p, UP, 0.0), depth);
        }
        // Wet ground: darker, and a mirror sheen (Schlick's Fresnel) reflecting the sky and
        // the lamps, strongest in the road's puddles.
        let wet = a.wetness
            * match g {
                Ground::Road | Ground::Crossing | Ground::Parking => {
                    let puddle = value_noise(p.x * 0.45 + 31.0, p.y * 0.45 - 7.0);
                    0.55 + 0.45 * ((puddle - 0.55) * 6.0).clamp(0.0, 1.0)
                }
                Ground::Sidewalk => 0.45,
                Ground::Terrain => 0.1,
                Ground::Building => 0.3,
            };
        let albedo = scale(albedo, 1.0 - 0.4 * wet);
        let mut c = self.lit(albedo, p, UP, 0.0);
        let n = ray.norm();
        let cos_view = (-ray.z / n).clamp(0.0, 1.0) as f32;
        let m = 1.0 - cos_view;
        let m2 = m * m;
        let fresnel = 0.02 + 0.98 * m2 * m2 * m;
        let mirror = Vec3::new(ray.x / n, ray.y / n, -ray.z / n);
        let mut reflected = a.sky(mirror);
        self.lights.glints(p, mirror, &mut reflected);
        let k = (fresnel * wet * 0.9).min(1.0);
        c = [0, 1, 2].map(|i| c[i] + (reflected[i] - c[i]) * k);
        a.haze(c, depth)
    }

    /// Colour of a mesh surface at `p`.
    pub fn surface(&self, s: &Surface, t: &Triangle, p: Vec3, ray: Vec3, depth: f64) -> [f32; 3] {
        let a = self.app;
        // Runs of pixels show the same triangle: keep its normal.
        let key = t as *const Triangle as usize;
        let mut n = match self.last_normal.get() {
            (k, n) if k == key => n,
            _ => {
                let n = (t.v[1] - t.v[0]).cross(t.v[2] - t.v[0]).normalized();
                self.last_normal.set((key, n));
                n
            }
        };
        if n.dot(ray) > 0.0 {
            n = -n;
        }
        let m = &s.material;
        if m.texture == Texture::Glass {
            let sky = a.sky(Vec3::new(ray.x, ray.y, -ray.z));
            return a.haze(lerp3([0.05, 0.07, 0.09], sky, 0.35), depth);
        }
        let grain = value_noise(p.x * 8.0 + p.z * 3.0, p.y * 8.0 - p.z * 5.0);
        let (albedo, glow) = match m.texture {
            Texture::Plain | Texture::Glass => (m.albedo, 0.0),
            Texture::Grain => (scale(m.albedo, 0.9 + 0.2 * grain), 0.0),
            Texture::Foliage => (
                scale(
                    m.albedo,
                    0.6 + 0.8 * value_noise(p.x * 3.0 + p.z * 2.0, p.y * 3.0 - p.z * 2.0),
                ),
                0.0,
            ),
            Texture::Facade { style } => facade(m.albedo, style, n, p, grain, a.lamps_on()),
        };
        let albedo = if a.wetness > 0.0 {
            scale(albedo, 1.0 - 0.15 * a.wetness)
        } else {
            albedo
        };
        a.haze(self.lit(albedo, p, n, m.emissive + glow), depth)
    }

    /// Rain streaks, exposure, sensor noise and quantisation of a linear colour at pixel
    /// (i, j).
    pub fn finish(&self, c: [f32; 3], i: usize, j: usize) -> [u8; 3] {
        let a = self.app;
        let mut c = c;
        if let (Some(rain), Some(layout)) = (&a.rain, &self.streaks) {
            let k = if i < self.width {
                self.streak_mask
                    .get(j * self.width + i)
                    .copied()
                    .unwrap_or(0.0)
            } else {
                layout.at(i, j)
            };
            if k > 0.0 {
                c = lerp3(c, rain.color, k);
            }
        }
        // Uniform noise of standard deviation `noise` (half-width sqrt(3) sigma).
        let n = (unit_hash(i as u32, j as u32, self.noise_key) - 0.5) * a.noise * 3.4641;
        let e = a.exposure;
        let q = |v: f32| (gamma(v * e) + n + 0.5).clamp(0.0, 255.0) as u8;
        [q(c[0]), q(c[1]), q(c[2])]
    }
}

/// A frame's rain streak layout: streaks stand in columns of the sheared image (along a
/// streak `u = x - slant y` is constant), at most one in each segment of a column, each
/// placed and sized by hashes of its column and segment.
struct StreakLayout {
    slant: f32,
    column_px: f32,
    segment_px: f32,
    half_width: f32,
    length_px: (f32, f32),
    density: f32,
    alpha: f32,
    key: u32,
}

/// One column's streak line and segment phase.
struct StreakColumn {
    centre: f32,
    phase_px: f32,
}

impl StreakLayout {
    fn new(rain: &Rain, rows_scale: f32, salt: u64) -> Self {
        let s = rows_scale.max(0.25);
        Self {
            slant: rain.slant,
            column_px: rain.column_px * s,
            segment_px: rain.segment_px * s,
            half_width: 0.55 + 0.25 * s,
            length_px: (rain.length_px.0 * s, rain.length_px.1 * s),
            density: rain.density,
            alpha: rain.alpha,
            key: fold(rain.seed ^ salt),
        }
    }

    fn column(&self, col: i32) -> StreakColumn {
        let hc = hash32(col as u32, 0x51ED_270B, self.key);
        let free = (self.column_px - 2.0 * self.half_width).max(0.0);
        StreakColumn {
            centre: col as f32 * self.column_px + self.half_width + unit16(hc) * free,
            phase_px: unit16(hc >> 16) * self.segment_px,
        }
    }

    /// The streak in segment `seg` of column `col`, if any: where it starts and how long
    /// it is, along v = y + phase.
    fn segment(&self, col: i32, seg: i32) -> Option<(f32, f32)> {
        let h = hash32(col as u32, seg as u32, self.key);
        if unit16(h) >= self.density {
            return None;
        }
        let (l0, l1) = self.length_px;
        let len = l0 + (l1 - l0) * unit16(h >> 16);
        let h2 = hash32(h, 0x2545_F491, self.key);
        let start = seg as f32 * self.segment_px + unit16(h2) * (self.segment_px - len).max(0.0);
        Some((start, len))
    }

    /// Opacity at a point `across` pixels beside a streak's line, a fraction `along` of
    /// its length down it: brightest along the middle.
    fn opacity(&self, across: f32, along: f32) -> f32 {
        if across >= self.half_width || !(0.0..1.0).contains(&along) {
            return 0.0;
        }
        self.alpha * (1.0 - across / self.half_width) * (4.0 * along * (1.0 - along)).min(1.0)
    }

    /// How much of pixel (i, j) a streak covers, 0 to `alpha`.
    fn at(&self, i: usize, j: usize) -> f32 {
        let (x, y) = (i as f32 + 0.5, j as f32 + 0.5);
        let u = x - self.slant * y;
        let col = floor_f32(u / self.column_px) as i32;
        let c = self.column(col);
        let across = (u - c.centre).abs();
        if across >= self.half_width {
            return 0.0;
        }
        let v = y + c.phase_px;
        let seg = floor_f32(v / self.segment_px) as i32;
        match self.segment(col, seg) {
            Some((start, len)) => self.opacity(across, (v - start) / len),
            None => 0.0,
        }
    }

    /// Every pixel's streak opacity for a `width` x `height` image, drawn streak by streak
    /// (the same values as [`Self::at`] pixel by pixel, for a fraction of the work).
    fn mask(&self, width: usize, height: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; width * height];
        let (w, h) = (width as f32, height as f32);
        let u_lo = (-self.slant * h).min(0.0) - 1.0;
        let u_hi = w + (-self.slant * h).max(0.0) + 1.0;
        let c0 = floor_f32(u_lo / self.column_px) as i32;
        let c1 = floor_f32(u_hi / self.column_px) as i32;
        for col in c0..=c1 {
            let c = self.column(col);
            let s0 = floor_f32(c.phase_px / self.segment_px) as i32;
            let s1 = floor_f32((h + c.phase_px) / self.segment_px) as i32;
            for seg in s0..=s1 {
                let Some((start, len)) = self.segment(col, seg) else {
                    continue;
                };
                // Rows whose centre y (v = y + phase) falls in [start, start + len).
                let j0 = (start - c.phase_px - 0.5).max(0.0);
                let j1 = (start + len - c.phase_px - 0.5).min(h - 1.0);
                let (j0, j1) = (ceil_f32(j0) as i64, floor_f32(j1) as i64);
                for j in j0.max(0)..=j1.min(height as i64 - 1) {
                    let y = j as f32 + 0.5;
                    let along = (y + c.phase_px - start) / len;
                    let x_mid = c.centre + self.slant * y;
                    let i0 = ceil_f32(x_mid - self.half_width - 0.5).max(0.0) as i64;
                    let i1 = floor_f32(x_mid + self.half_width - 0.5).min(w - 1.0) as i64;
                    for i in i0..=i1 {
                        let u = i as f32 + 0.5 - self.slant * y;
                        // Pixels near the line but in the next column belong to that one.
                        if floor_f32(u / self.column_px) as i32 != col {
                            continue;
                        }
                        let k = self.opacity((u - c.centre).abs(), along);
                        if k > 0.0 {
                            out[j as usize * width + i as usize] = k;
                        }
                    }
                }
            }
        }
        out
    }
}

fn unit16(bits: u32) -> f32 {
    (bits & 0xFFFF) as f32 * (1.0 / 65536.0)
}

/// Windows on a grid of storeys (3.2 m) and bays; `style` varies bay width and window size.
/// With `lamps_on` three windows in ten are lit. Returns albedo and glow.
fn facade(
    wall: [f32; 3],
    style: u8,
    n: Vec3,
    p: Vec3,
    grain: f32,
    lamps_on: bool,
) -> ([f32; 3], f32) {
    if n.z.abs() > 0.5 {
        return (scale(wall, 0.8), 0.0);
    }
    let along = if n.x.abs() > n.y.abs() { p.y } else { p.x };
    let bay = 2.2 + 0.4 * (style % 4) as f64;
    let (u, v) = (frac(along / bay), frac(p.z / 3.2));
    let window_w = 0.35 + 0.1 * (style / 4) as f64;
    let is_window = p.z > 1.0 && (u - 0.5).abs() < window_w / 2.0 && (0.3..0.8).contains(&v);
    if !is_window {
        return (scale(wall, 0.85 + 0.3 * grain), 0.0);
    }
    if lamps_on {
        let (bay_k, storey) = (floor_f64(along / bay) as i64, floor_f64(p.z / 3.2) as i64);
        // Which way the wall faces (its position would flicker on a wall at a round x).
        let side = if n.x.abs() > n.y.abs() {
            (n.x > 0.0) as i64
        } else {
            2 + (n.y > 0.0) as i64
        };
        if hash3(bay_k, storey, side + 4 * style as i64) < 0.3 {
            return ([0.9, 0.72, 0.45], 0.3);
        }
    }
    ([0.08, 0.10, 0.13], 0.0)
}

// ---------------------------------------------------------------------------------------------
// Point lights, binned on a grid of the ground around the camera

#[derive(Clone, Copy, Debug)]
struct Packed {
    pos: Vec3,
    /// Position relative to the grid's origin (at z = 0), single precision.
    rel: [f32; 3],
    /// Colour times intensity.
    rgb: [f32; 3],
    r2: f32,
    inv_r2: f32,
    dir: [f32; 3],
    cone_cos: f32,
    inv_cone: f32,
    spot: bool,
}

const LIGHT_CELL_M: f64 = 4.0;
const MAX_LIGHT_CELLS: usize = 128;

/// A frame's point lights, each listed in the ground cells its range reaches.
#[derive(Clone, Debug, Default)]
struct LightGrid {
    lights: Vec<Packed>,
    origin: Vec2,
    inv_cell: f64,
    width: usize,
    height: usize,
    /// Cell k's lights are `items[start[k]..start[k + 1]]`.
    start: Vec<u32>,
    items: Vec<u32>,
}

impl LightGrid {
    /// The grid of the `lights` that may light what a camera at `eye` looking along
    /// `forward` (horizontal) sees: those within drawing range and not wholly behind it.
    fn new(lights: &[PointLight], eye: Vec2, forward: Vec2) -> Self {
        let reach = super::DRAW_RANGE_M;
        let fwd = forward.normalized();
        let packed: Vec<Packed> = lights
            .iter()
            .filter(|l| {
                let range = l.range_m as f64;
                let rel = l.position.xy() - eye;
                l.intensity > 0.0
                    && range > 0.0
                    && rel.norm() < reach + range
                    && rel.dot(fwd) > -(range + 5.0)
            })
            .map(|l| {
                let spot = l.direction.norm() > 0.0 && l.cone_cos > -1.0;
                let d = l.direction.normalized();
                Packed {
                    pos: l.position,
                    rel: [0.0; 3],
                    rgb: scale(l.color, l.intensity),
                    r2: l.range_m * l.range_m,
                    inv_r2: 1.0 / (l.range_m * l.range_m),
                    dir: [d.x as f32, d.y as f32, d.z as f32],
                    cone_cos: l.cone_cos,
                    inv_cone: 1.0 / (1.0 - l.cone_cos).max(1e-3),
                    spot,
                }
            })
            .collect();
        if packed.is_empty() {
            return Self::default();
        }
        let range = |l: &Packed| l.r2.sqrt() as f64;
        let (mut lo, mut hi) = (
            Vec2::new(f64::INFINITY, f64::INFINITY),
            Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for l in &packed {
            let r = range(l);
            lo = Vec2::new(lo.x.min(l.pos.x - r), lo.y.min(l.pos.y - r));
            hi = Vec2::new(hi.x.max(l.pos.x + r), hi.y.max(l.pos.y + r));
        }
        let size = (hi.x - lo.x).max(hi.y - lo.y);
        let cell = LIGHT_CELL_M.max(size / MAX_LIGHT_CELLS as f64);
        let width = ((hi.x - lo.x) / cell) as usize + 1;
        let height = ((hi.y - lo.y) / cell) as usize + 1;
        let r_cell = cell * std::f64::consts::FRAC_1_SQRT_2;
        // Every (cell, light) pair where the light's range meets the cell and, for a spot
        // pointing sideways (a headlight), its cone may: the cone is widened by 5 degrees
        // for the spot's tilt and by the cell's angular radius (conservatively, since
        // cos(a + d) >= cos(a) - d and d <= pi/2 r_cell / distance).
        let (cos_m, sin_m) = (0.996_194_7, 0.087_155_74);
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        for (i, l) in packed.iter().enumerate() {
            let r = range(l);
            let r2 = l.r2 as f64;
            let x0 = ((l.pos.x - r - lo.x) / cell) as usize;
            let x1 = (((l.pos.x + r - lo.x) / cell) as usize).min(width - 1);
            let y0 = ((l.pos.y - r - lo.y) / cell) as usize;
            let y1 = (((l.pos.y + r - lo.y) / cell) as usize).min(height - 1);
            let horizontal = Vec2::new(l.dir[0] as f64, l.dir[1] as f64);
            let sideways = l.spot && horizontal.norm() >= 0.5;
            let h = horizontal.normalized();
            let cos_t = l.cone_cos as f64;
            let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
            let cos_w = cos_t * cos_m - sin_t * sin_m;
            let gap = |d: f64| (d.abs() - 0.5 * cell).max(0.0);
            for y in y0..=y1 {
                let cy = lo.y + (y as f64 + 0.5) * cell - l.pos.y;
                let gy = gap(cy);
                for x in x0..=x1 {
                    let cx = lo.x + (x as f64 + 0.5) * cell - l.pos.x;
                    let gx = gap(cx);
                    if gx * gx + gy * gy >= r2 {
                        continue;
                    }
                    if sideways {
                        let dist = (cx * cx + cy * cy).sqrt();
                        if cx * h.x + cy * h.y < cos_w * dist - std::f64::consts::FRAC_PI_2 * r_cell
                        {
                            continue;
                        }
                    }
                    pairs.push(((y * width + x) as u32, i as u32));
                }
            }
        }
        let mut start = vec![0u32; width * height + 1];
        for &(c, _) in &pairs {
            start[c as usize + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; pairs.len()];
        for &(c, i) in &pairs {
            items[fill[c as usize] as usize] = i;
            fill[c as usize] += 1;
        }
        let mut packed = packed;
        for l in &mut packed {
            l.rel = [
                (l.pos.x - lo.x) as f32,
                (l.pos.y - lo.y) as f32,
                l.pos.z as f32,
            ];
        }
        Self {
            lights: packed,
            origin: lo,
            inv_cell: 1.0 / cell,
            width,
            height,
            start,
            items,
        }
    }

    fn near(&self, p: Vec3) -> &[u32] {
        if self.lights.is_empty() {
            return &[];
        }
        let (x, y) = (
            (p.x - self.origin.x) * self.inv_cell,
            (p.y - self.origin.y) * self.inv_cell,
        );
        if !(x >= 0.0 && y >= 0.0) {
            return &[];
        }
        let (x, y) = (x as usize, y as usize);
        if x >= self.width || y >= self.height {
            return &[];
        }
        let k = y * self.width + x;
        &self.items[self.start[k] as usize..self.start[k + 1] as usize]
    }

    /// Adds the lamps' light on a surface at `p` with unit `normal`: 1/d^2, Lambert, a
    /// smooth fade to the range, the spot's cone.
    #[inline]
    fn diffuse(&self, p: Vec3, normal: Vec3, out: &mut [f32; 3]) {
        if self.lights.is_empty() {
            return;
        }
        let q = self.local(p);
        let (nx, ny, nz) = (normal.x as f32, normal.y as f32, normal.z as f32);
        for &k in self.near(p) {
            let l = &self.lights[k as usize];
            let (dx, dy, dz) = (l.rel[0] - q[0], l.rel[1] - q[1], l.rel[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            let along = nx * dx + ny * dy + nz * dz;
            if d2 >= l.r2 || along <= 0.0 {
                continue;
            }
            // along / d (Lambert) / (d^2 + 1) (falloff), with one root and one division.
            let soft = d2 + 1.0;
            let inv = 1.0 / (d2.sqrt() * soft);
            let fade = 1.0 - d2 * l.inv_r2;
            let mut k = along * fade * fade * inv;
            if l.spot {
                let c = -(dx * l.dir[0] + dy * l.dir[1] + dz * l.dir[2]) * inv * soft;
                let s = ((c - l.cone_cos) * l.inv_cone).min(1.0);
                if s <= 0.0 {
                    continue;
                }
                k *= s;
            }
            for (o, c) in out.iter_mut().zip(l.rgb) {
                *o += c * k;
            }
        }
    }

    /// Adds the lamps' glints seen in a wet surface at `p` along the unit mirror direction.
    fn glints(&self, p: Vec3, mirror: Vec3, out: &mut [f32; 3]) {
        if self.lights.is_empty() {
            return;
        }
        let q = self.local(p);
        let (mx, my, mz) = (mirror.x as f32, mirror.y as f32, mirror.z as f32);
        for &k in self.near(p) {
            let l = &self.lights[k as usize];
            let (dx, dy, dz) = (l.rel[0] - q[0], l.rel[1] - q[1], l.rel[2] - q[2]);
            let d2 = dx * dx + dy * dy + dz * dz;
            let along = mx * dx + my * dy + mz * dz;
            // Within about 25 degrees of the mirror direction.
            if d2 >= l.r2 || along <= 0.0 || along * along <= 0.81 * d2 {
                continue;
            }
            let c = along / d2.sqrt();
            let c2 = c * c;
            let c8 = c2 * c2 * c2 * c2;
            let fade = 1.0 - d2 * l.inv_r2;
            let k = c8 * c8 * c8 * c8 * fade * fade * 4.0 / (d2 + 1.0);
            for (o, c) in out.iter_mut().zip(l.rgb) {
                *o += c * k;
            }
        }
    }

    /// A point relative to the grid's origin, single precision.
    fn local(&self, p: Vec3) -> [f32; 3] {
        [
            (p.x - self.origin.x) as f32,
            (p.y - self.origin.y) as f32,
            p.z as f32,
        ]
    }
}

// ---------------------------------------------------------------------------------------------
// Small helpers

/// Smallest value the gamma table resolves (2^-24, encoded 0.1 of a step); below it 0.
const GAMMA_FLOOR_BITS: u32 = 103 << 23;
/// Table entries per power of two: 2^(23 - GAMMA_SHIFT) (the mantissa's top 7 bits).
const GAMMA_SHIFT: u32 = 16;
const GAMMA_ENTRIES: usize = (((127 << 23) - GAMMA_FLOOR_BITS) >> GAMMA_SHIFT) as usize + 1;

/// 255 v^(1/2.2) (8-bit gamma 2.2 encoding) from a table indexed by the float's exponent and
/// top mantissa bits, interpolated linearly in between: within 0.01 of a step, with no
/// call to a platform `powf`, so the same on every machine.
#[inline]
fn gamma(v: f32) -> f32 {
    static TABLE: LazyLock<Vec<f32>> = LazyLock::new(|| {
        (0..GAMMA_ENTRIES)
            .map(|k| {
                let x = f32::from_bits(GAMMA_FLOOR_BITS + ((k as u32) << GAMMA_SHIFT)) as f64;
                (255.0 * libm::pow(x.min(1.0), 1.0 / 2.2)) as f32
            })
            .collect()
    });
    if v >= 1.0 {
        return 255.0;
    }
    // Negative values and NaN fall here too: their bit patterns are above 1.0's.
    let bits = v.to_bits();
    if !(GAMMA_FLOOR_BITS..(127 << 23)).contains(&bits) {
        return 0.0;
    }
    let off = bits - GAMMA_FLOOR_BITS;
    let k = (off >> GAMMA_SHIFT) as usize;
    let t = (off & ((1 << GAMMA_SHIFT) - 1)) as f32 * (1.0 / (1 << GAMMA_SHIFT) as f32);
    let table = &*TABLE;
    table[k] + (table[k + 1] - table[k]) * t
}

/// Optical depths the transmittance table covers, and its entries per unit.
const TRANSMITTANCE_MAX: f32 = 24.0;
const TRANSMITTANCE_PER_UNIT: f32 = 128.0;

/// exp(-x) for x >= 0 from a table (libm-built), interpolated: within 1e-5.
#[inline]
fn transmittance(x: f32) -> f32 {
    static TABLE: LazyLock<Vec<f32>> = LazyLock::new(|| {
        let n = (TRANSMITTANCE_MAX * TRANSMITTANCE_PER_UNIT) as usize + 2;
        (0..n)
            .map(|k| exp(-(k as f64) / TRANSMITTANCE_PER_UNIT as f64) as f32)
            .collect()
    });
    if x.is_nan() || x >= TRANSMITTANCE_MAX {
        return 0.0;
    }
    let s = x.max(0.0) * TRANSMITTANCE_PER_UNIT;
    let k = s as usize;
    let table = &*TABLE;
    table[k] + (table[k + 1] - table[k]) * (s - k as f32)
}

/// Folds a 64-bit seed to 32 bits.
fn fold(seed: u64) -> u32 {
    (seed ^ (seed >> 32)) as u32
}

/// 32-bit integer hash (lowbias32-style mixing).
#[inline]
fn hash32(x: u32, y: u32, key: u32) -> u32 {
    let mut h = x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77) ^ key;
    h ^= h >> 16;
    h = h.wrapping_mul(0x7FEB_352D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846C_A68B);
    h ^ (h >> 16)
}

/// [`hash32`] to [0, 1).
#[inline]
fn unit_hash(x: u32, y: u32, key: u32) -> f32 {
    (hash32(x, y, key) >> 8) as f32 * (1.0 / (1 << 24) as f32)
}

#[inline]
fn floor_f64(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

fn floor_f32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

fn ceil_f32(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t < x { t + 1.0 } else { t }
}

fn frac(x: f64) -> f64 {
    x - floor_f64(x)
}

fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    c.map(|v| v * k)
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t)
}

/// Integer hash (a small avalanche mix).
fn mix64(x: i64, y: i64, z: u64) -> u64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ z.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h
}

/// Integer hash to [0, 1).
fn hash3(x: i64, y: i64, z: i64) -> f64 {
    (mix64(x, y, z as u64) >> 11) as f64 / (1u64 << 53) as f64
}

/// Bilinear value noise in [0, 1) (smoothstep-blended hashes of the integer lattice).
#[inline]
fn value_noise(x: f64, y: f64) -> f32 {
    let (x0, y0) = (floor_f64(x), floor_f64(y));
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (ix, iy) = (x0 as i64 as u32, y0 as i64 as u32);
    let corner =
        |dx: u32, dy: u32| unit_hash(ix.wrapping_add(dx), iy.wrapping_add(dy), 0x6E01_5EED);
    let (a, b) = (corner(0, 0), corner(1, 0));
    let (c, d) = (corner(0, 1), corner(1, 1));
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{Material, Mesh};
    use wayguard_core::camera::{CameraPose, Intrinsics};
    use wayguard_core::labels::id;

    fn camera(width: usize, height: usize) -> Camera {
        let pose = CameraPose {
            position: Vec3::new(0.0, 0.0, 1.6),
            yaw: 0.0,
            pitch: 0.0,
        };
        Camera::new(pose, Intrinsics::from_fov(width, height, PI / 2.0))
    }

    /// The first appearance drawn with these conditions.
    fn find(time: TimeOfDay, weather: Weather) -> Appearance {
        (0..10_000)
            .map(Appearance::draw)
            .find(|a| a.conditions.time_of_day == time && a.conditions.weather == weather)
            .unwrap()
    }

    #[test]
    fn drawing_is_deterministic_and_varies_with_the_seed() {
        for seed in 0..200 {
            assert_eq!(Appearance::draw(seed), Appearance::draw(seed));
        }
        let distinct: std::collections::BTreeSet<u64> = (0..200)
            .map(|s| Appearance::draw(s).sun.x.to_bits())
            .collect();
        assert_eq!(distinct.len(), 200);
    }

    #[test]
    fn times_of_day_and_weathers_come_at_their_rates() {
        let n = 2000;
        let mut times = [0usize; 3];
        let mut weathers = [0usize; 4];
        for seed in 0..n {
            let a = Appearance::draw(seed as u64 * 7919 + 13);
            let c = a.conditions;
            times[c.time_of_day as usize] += 1;
            weathers[c.weather as usize] += 1;
            // Each condition's ranges.
            match c.time_of_day {
                TimeOfDay::Day => assert!((20.0..=70.0).contains(&c.sun_elevation_deg)),
                TimeOfDay::Dusk => assert!((8.0..=20.0).contains(&c.sun_elevation_deg)),
                TimeOfDay::Night => {
                    assert!(c.sun_elevation_deg < 0.0 && c.sun_intensity == 0.0);
                    assert!((0.05..=0.1).contains(&c.ambient), "{}", c.ambient);
                    assert!(!a.casts_shadows());
                }
            }
            assert_eq!(c.lamps_on, c.time_of_day == TimeOfDay::Night);
            assert_eq!(c.rain_streaks, c.weather == Weather::Rain);
            assert_eq!(a.rain.is_some(), c.weather == Weather::Rain);
            if c.weather == Weather::Fog {
                assert!((40.0..=150.0).contains(&c.visibility_m));
            } else {
                assert!(c.visibility_m >= 400.0);
            }
            if c.weather == Weather::Rain {
                assert!(c.wetness >= 0.6);
            }
            let el = c.sun_elevation_deg.to_radians();
            assert!((a.sun.z - wayguard_core::math::sin(el)).abs() < 1e-12);
        }
        let pct = |k: usize| 100.0 * k as f64 / n as f64;
        for (got, want) in times.iter().zip([60.0, 25.0, 15.0]) {
            assert!((pct(*got) - want).abs() < 5.0, "times {times:?}");
        }
        for (got, want) in weathers.iter().zip([50.0, 25.0, 15.0, 10.0]) {
            assert!((pct(*got) - want).abs() < 5.0, "weathers {weathers:?}");
        }
    }

    #[test]
    fn conditions_serialise() {
        let a = find(TimeOfDay::Dusk, Weather::Rain);
        let text = toml::to_string(&a.conditions).unwrap();
        assert!(text.contains("time_of_day = \"dusk\""), "{text}");
        assert!(text.contains("weather = \"rain\""), "{text}");
        let back: Conditions = toml::from_str(&text).unwrap();
        assert_eq!(back, a.conditions);
    }

    #[test]
    fn at_night_street_lights_light_the_ground_beneath_them() {
        let a = find(TimeOfDay::Night, Weather::Clear);
        let cam = camera(256, 130);
        let lamp = PointLight::street_lamp(Vec3::new(0.0, 0.0, 5.75));
        let shader = a.shader(None, &[lamp], &cam, 0);
        let ray = Vec3::new(1.0, 0.0, -0.2);
        let at = |x: f64| {
            let c = shader.ground(Ground::Road, false, false, Vec3::new(x, 0.3, 0.0), ray, 5.0);
            c.iter().sum::<f32>()
        };
        let (under, near, far) = (at(0.0), at(2.0), at(30.0));
        assert!(near > 4.0 * far, "2 m {near} vs 30 m {far}");
        assert!(under > 4.0 * far, "under {under} vs 30 m {far}");
        // Without lamps it is as dark as far away.
        let dark = a.shader(None, &[], &cam, 0);
        let off = dark.ground(
            Ground::Road,
            false,
            false,
            Vec3::new(2.0, 0.3, 0.0),
            ray,
            5.0,
        );
        assert!(off.iter().sum::<f32>() < near / 4.0);
        // By day the lamps are off whatever is passed.
        let day = find(TimeOfDay::Day, Weather::Clear);
        let p = Vec3::new(2.0, 0.3, 0.0);
        assert_eq!(
            day.shader(None, &[lamp], &cam, 0)
                .ground(Ground::Road, false, false, p, ray, 5.0),
            day.ground(Ground::Road, false, false, p, ray, 5.0)
        );
        // A headlight lights what is ahead of it, not behind.
        let head = PointLight::headlight(Vec3::new(0.0, 0.0, 0.7), Vec3::new(1.0, 0.0, -0.08));
        let shader = a.shader(None, &[head], &cam, 0);
        let wall = |x: f64, n: Vec3| {
            let t = Triangle {
                v: [
                    Vec3::new(x, -1.0, 0.0),
                    Vec3::new(x, 1.0, 0.0),
                    Vec3::new(x, 0.0, 2.0),
                ],
                surface: 0,
            };
            let s = Surface {
                label: id::WALL,
                instance: None,
                material: Material::plain([0.5; 3]),
            };
            shader.surface(&s, &t, Vec3::new(x, 0.0, 0.7), n, 5.0)[0]
        };
        assert!(wall(8.0, Vec3::new(1.0, 0.0, 0.0)) > 5.0 * wall(-8.0, Vec3::new(-1.0, 0.0, 0.0)));
    }

    #[test]
    fn lamps_glow_at_night() {
        let a = find(TimeOfDay::Night, Weather::Clear);
        let mut mesh = Mesh::default();
        let lit = mesh.add_surface(Surface {
            label: id::POLE,
            instance: None,
            material: Material {
                albedo: [1.0, 0.85, 0.6],
                texture: Texture::Plain,
                emissive: 1.0,
            },
        });
        let dark = mesh.add_surface(Surface {
            label: id::POLE,
            instance: None,
            material: Material::plain([1.0, 0.85, 0.6]),
        });
        let t = Triangle {
            v: [
                Vec3::new(5.0, -1.0, 0.0),
                Vec3::new(5.0, 1.0, 0.0),
                Vec3::new(5.0, 0.0, 2.0),
            ],
            surface: 0,
        };
        let ray = Vec3::new(1.0, 0.0, 0.0);
        let p = Vec3::new(5.0, 0.0, 1.0);
        let glow = a.finish(
            a.surface(&mesh.surfaces[lit as usize], &t, p, ray, 5.0),
            3,
            3,
        );
        let off = a.finish(
            a.surface(&mesh.surfaces[dark as usize], &t, p, ray, 5.0),
            3,
            3,
        );
        assert!(glow[0] > 200 && off[0] < 90, "glow {glow:?} off {off:?}");
    }

    #[test]
    fn shadows_darken_the_ground_through_the_shader() {
        let a = find(TimeOfDay::Day, Weather::Clear);
        let mut mesh = Mesh::default();
        let s = mesh.add_surface(Surface {
            label: id::WALL,
            instance: None,
            material: Material::plain([0.5; 3]),
        });
        mesh.cuboid(Vec3::new(0.0, 0.0, 1.0), Vec3::new(1.0, 1.0, 1.0), 0.0, s);
        let mut map = ShadowMap::new(a.sun, Vec2::ZERO, 30.0, 512).unwrap();
        map.add_triangles(&mesh.triangles);
        let cam = camera(256, 130);
        let shader = a.shader(Some(&map), &[], &cam, 0);
        let behind = Vec2::new(-a.sun.x, -a.sun.y).normalized() * 1.5;
        let ground = |q: Vec2| {
            let p = Vec3::from_xy(q, 0.0);
            shader.ground(
                Ground::Building,
                false,
                false,
                p,
                Vec3::new(1.0, 0.0, -0.2),
                5.0,
            )[1]
        };
        let (shade, sun) = (ground(behind), ground(-behind));
        assert!(shade < 0.6 * sun, "shadow {shade} vs sun {sun}");
        let plain = a.ground(
            Ground::Building,
            false,
            false,
            Vec3::from_xy(behind, 0.0),
            Vec3::new(1.0, 0.0, -0.2),
            5.0,
        )[1];
        assert!((plain - sun).abs() < 1e-6);
    }

    #[test]
    fn fog_hides_the_distance_and_wet_roads_shine() {
        let fog = find(TimeOfDay::Day, Weather::Fog);
        let ray = Vec3::new(1.0, 0.0, -0.02);
        let p = Vec3::new(80.0, 0.0, 0.0);
        let far = fog.ground(Ground::Road, false, false, p, ray, 300.0);
        for (c, h) in far.iter().zip(fog.haze_color) {
            assert!((c - h).abs() < 0.01);
        }
        assert_eq!(fog.sky(Vec3::new(1.0, 0.3, 0.0)), fog.haze_color);
        // Rain: at a grazing view the road reflects the sky and is brighter than when dry.
        let rain = find(TimeOfDay::Day, Weather::Rain);
        let mut dry = rain.clone();
        dry.wetness = 0.0;
        let p = Vec3::new(30.0, 0.5, 0.0);
        let wet = rain.ground(Ground::Road, false, false, p, ray, 30.0);
        let not = dry.ground(Ground::Road, false, false, p, ray, 30.0);
        assert!(wet[2] > not[2] * 1.2, "wet {wet:?} dry {not:?}");
    }

    #[test]
    fn rain_streaks_only_touch_the_finish_and_repeat_for_a_seed() {
        let rain = find(TimeOfDay::Day, Weather::Rain);
        let mut dry = rain.clone();
        dry.rain = None;
        let cam = camera(256, 130);
        let (w, h) = (256, 130);
        let image = |a: &Appearance, frame: u64| {
            let shader = a.shader(None, &[], &cam, frame);
            let mut out = Vec::with_capacity(w * h);
            for j in 0..h {
                for i in 0..w {
                    out.push(shader.finish([0.1, 0.1, 0.12], i, j));
                }
            }
            out
        };
        let (a, b) = (image(&rain, 4), image(&dry, 4));
        let changed = a.iter().zip(&b).filter(|(x, y)| x != y).count();
        let share = changed as f64 / (w * h) as f64;
        assert!(share > 0.003 && share < 0.08, "{changed} streak pixels");
        assert!(
            a.iter().zip(&b).all(|(x, y)| x[0] >= y[0]),
            "streaks are bright"
        );
        assert_eq!(a, image(&rain, 4), "same frame, same streaks");
        assert_ne!(a, image(&rain, 5), "streaks move between frames");
        // Drawn streak by streak, the mask matches the streaks pixel by pixel.
        for (frame, rows) in [(4u64, 130usize), (9, 260), (1, 64)] {
            let cols = 2 * rows;
            let layout = StreakLayout::new(rain.rain.as_ref().unwrap(), rows as f32 / 130.0, frame);
            let mask = layout.mask(cols, rows);
            for j in 0..rows {
                for i in 0..cols {
                    assert_eq!(mask[j * cols + i], layout.at(i, j), "pixel ({i}, {j})");
                }
            }
            assert!(mask.iter().any(|&k| k > 0.0));
        }
        // The other stages never see them.
        let ray = Vec3::new(1.0, 0.2, -0.1);
        let p = Vec3::new(10.0, 2.0, 0.0);
        assert_eq!(rain.sky(ray), dry.sky(ray));
        assert_eq!(
            rain.ground(Ground::Road, false, false, p, ray, 10.0),
            dry.ground(Ground::Road, false, false, p, ray, 10.0)
        );
        // No rain, no streaks.
        let clear = find(TimeOfDay::Day, Weather::Clear);
        let mut none = clear.clone();
        none.rain = None;
        assert_eq!(image(&clear, 4), image(&none, 4));
    }

    #[test]
    fn gamma_table_matches_the_power_law() {
        let mut worst = 0.0f64;
        for k in 0..=1_000_000 {
            let v = k as f32 / 1_000_000.0;
            let exact = 255.0 * libm::pow(v as f64, 1.0 / 2.2);
            worst = worst.max((gamma(v) as f64 - exact).abs());
        }
        assert!(worst < 0.12, "{worst}");
        for v in [1e-6f32, 1e-5, 3e-4, 0.01, 0.2, 0.73, 0.999] {
            let exact = 255.0 * libm::pow(v as f64, 1.0 / 2.2);
            assert!((gamma(v) as f64 - exact).abs() < 0.01, "{v}");
        }
        assert_eq!(gamma(-1.0), 0.0);
        assert_eq!(gamma(-0.0), 0.0);
        assert_eq!(gamma(f32::NAN), 0.0);
        assert_eq!(gamma(f32::NEG_INFINITY), 0.0);
        assert_eq!(gamma(3.0), 255.0);
        assert_eq!(gamma(f32::INFINITY), 255.0);
        let mut worst = 0.0f64;
        for k in 0..=30_000 {
            let x = k as f32 / 1000.0;
            worst = worst.max((transmittance(x) as f64 - exp(-x as f64)).abs());
        }
        assert!(worst < 1e-5, "{worst}");
        assert_eq!(transmittance(f32::INFINITY), 0.0);
    }

    #[test]
    fn lights_are_binned_without_losing_any() {
        // Lamps on a 20 m grid: the binned sum equals the sum over every lamp.
        let mut lamps: Vec<PointLight> = (0..15)
            .flat_map(|x| {
                (0..15).map(move |y| {
                    PointLight::street_lamp(Vec3::new(
                        x as f64 * 20.0 - 140.0,
                        y as f64 * 20.0 - 140.0,
                        5.75,
                    ))
                })
            })
            .collect();
        for k in 0..40 {
            let pos = Vec2::new((k % 8) as f64 * 31.0 - 120.0, (k / 8) as f64 * 47.0 - 110.0);
            vehicle_lamps(&mut lamps, VehicleKind::Car, pos, k as f64 * 0.7);
        }
        let grid = LightGrid::new(&lamps, Vec2::ZERO, Vec2::new(1.0, 0.0));
        let singles: Vec<LightGrid> = lamps
            .iter()
            .map(|l| LightGrid::new(std::slice::from_ref(l), Vec2::ZERO, Vec2::new(1.0, 0.0)))
            .collect();
        let mut lit = 0;
        let mut worst = 0.0f32;
        for k in 0..40_000 {
            let p = Vec3::new(
                (k % 200) as f64 * 1.37 - 130.0,
                (k / 200) as f64 * 1.29 - 120.0,
                (k % 7) as f64 * 0.3,
            );
            let normal = if k % 2 == 0 {
                UP
            } else {
                Vec3::new(cos(k as f64), sin(k as f64), 0.0)
            };
            let mut binned = [0.0f32; 3];
            grid.diffuse(p, normal, &mut binned);
            let mut all = [0.0f32; 3];
            for g in &singles {
                g.diffuse(p, normal, &mut all);
            }
            worst = worst.max((binned[0] - all[0]).abs() / all[0].max(1.0));
            lit += (all[0] > 0.01) as usize;
        }
        assert!(worst < 1e-3, "{worst}");
        assert!(lit > 10_000, "{lit}");
    }
}
