//! Shading: materials with procedural textures from world coordinates, sun light with cast
//! shadows, sky light, street lights and vehicle lamps at night, wet roads, distance haze and
//! fog, rain streaks, exposure and sensor noise, all drawn per episode from a seed (domain
//! randomisation).
//!
//! [`Appearance`] is an episode's look. A frame shades through a [`Shader`], which adds what
//! changes from frame to frame: the sun's shadow map, the point lights near the camera, and a
//! frame number that moves sensor noise and rain streaks. `Appearance`'s own `sky`, `ground`,
//! `surface` and `finish` shade as a frame without shadows or point lights.

mod facade;
mod helpers;
mod lights;
mod rain;
#[cfg(test)]
mod tests;

use super::mesh::{Surface, Texture, Triangle};
use super::shadow::{ShadowMap, sun_casts_shadows};
use facade::*;
use helpers::*;
pub use lights::*;
use rain::*;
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
