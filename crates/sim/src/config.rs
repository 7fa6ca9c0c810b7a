//! The network's hyper-parameters (docs/design/cconv.md, "The paper's network"). The
//! paper's values are the default; smaller presets change channels, kernel size or radius.

/// Shape of a CConv network in the paper's family.
#[derive(Clone, Debug, PartialEq)]
pub struct NetworkConfig {
    /// Output channels of the layers after the first: the paper's `[32, 64, 64, 3]`.
    /// The first entry is each of the three first-layer branches' width.
    pub layer_channels: Vec<usize>,
    /// `[K_d, K_h, K_w]`.
    pub kernel_size: [usize; 3],
    pub particle_radius: f32,
    /// Filter extent = `radius_scale · 6 · particle_radius` (the ball's diameter).
    pub radius_scale: f32,
    /// Time step of one network step (the 50 fps frame).
    pub dt: f32,
    pub gravity: [f32; 3],
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            layer_channels: vec![32, 64, 64, 3],
            kernel_size: [4, 4, 4],
            particle_radius: 0.025,
            radius_scale: 1.5,
            dt: 1.0 / 50.0,
            gravity: [0.0, -9.81, 0.0],
        }
    }
}

impl NetworkConfig {
    /// The filter diameter, rounded once to f32 like `np.float32(1.5·6·0.025)`.
    pub fn filter_extent(&self) -> f32 {
        (self.radius_scale as f64 * 6.0 * self.particle_radius as f64) as f32
    }

    /// Search radius: half the extent (0.1125 for the paper).
    pub fn radius(&self) -> f32 {
        0.5 * self.filter_extent()
    }

    /// Spatial cells of one kernel, `K_d·K_h·K_w`.
    pub fn kernel_cells(&self) -> usize {
        self.kernel_size.iter().product()
    }

    /// Every parameter tensor of the network with its shape, in state_dict order.
    pub fn parameter_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let [kd, kh, kw] = self.kernel_size;
        let ch = &self.layer_channels;
        let mut v = Vec::new();
        let conv = |v: &mut Vec<(String, Vec<usize>)>, name: &str, cin: usize, cout: usize| {
            v.push((format!("{name}.kernel"), vec![kd, kh, kw, cin, cout]));
            v.push((format!("{name}.bias"), vec![cout]));
        };
        let dense = |v: &mut Vec<(String, Vec<usize>)>, name: &str, cin: usize, cout: usize| {
            v.push((format!("{name}.weight"), vec![cout, cin]));
            v.push((format!("{name}.bias"), vec![cout]));
        };
        conv(&mut v, "conv0_fluid", 4, ch[0]);
        conv(&mut v, "conv0_obstacle", 3, ch[0]);
        dense(&mut v, "dense0_fluid", 4, ch[0]);
        let mut cin = 3 * ch[0];
        for (i, &cout) in ch.iter().enumerate().skip(1) {
            conv(&mut v, &format!("conv{i}"), cin, cout);
            dense(&mut v, &format!("dense{i}"), cin, cout);
            cin = cout;
        }
        v
    }
}

impl NetworkConfig {
    /// The config as JSON (stored in model and checkpoint files).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "layer_channels": self.layer_channels,
            "kernel_size": self.kernel_size,
            "particle_radius": self.particle_radius,
            "radius_scale": self.radius_scale,
            "dt": self.dt,
            "gravity": self.gravity,
        })
    }

    /// Parses [`NetworkConfig::to_json`]'s output; the error names the field.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, ConfigError> {
        let err = |field: &str, problem: String| ConfigError {
            field: field.to_string(),
            problem,
        };
        let field = |k: &str| v.get(k).ok_or_else(|| err(k, "missing".into()));
        let floats = |k: &str| -> Result<Vec<f64>, ConfigError> {
            field(k)?
                .as_array()
                .and_then(|a| a.iter().map(|x| x.as_f64()).collect())
                .ok_or_else(|| err(k, "is not a list of numbers".into()))
        };
        // Every value is used as an f32: one beyond its range is refused here, by name,
        // rather than turning into infinity in the first step.
        let to_f32 = |k: &str, x: f64| -> Result<f32, ConfigError> {
            let y = x as f32;
            if y.is_finite() {
                Ok(y)
            } else {
                Err(err(k, format!("is {x:e}, beyond the f32 range")))
            }
        };
        let positive = |k: &str| -> Result<f32, ConfigError> {
            let x = field(k)?
                .as_f64()
                .ok_or_else(|| err(k, "is not a number".into()))?;
            let y = to_f32(k, x)?;
            if y > 0.0 {
                Ok(y)
            } else {
                Err(err(k, format!("is {x:e}, must be positive")))
            }
        };
        // Integer fields: whole numbers in 1..=max (a width or size, not a float).
        let whole = |k: &str, xs: &[f64], max: f64| -> Result<Vec<usize>, ConfigError> {
            xs.iter()
                .map(|&x| {
                    if x.fract() == 0.0 && (1.0..=max).contains(&x) {
                        Ok(x as usize)
                    } else {
                        Err(err(
                            k,
                            format!("holds {x:e}, expected whole numbers in 1..={max}"),
                        ))
                    }
                })
                .collect()
        };
        let channels = whole("layer_channels", &floats("layer_channels")?, 65536.0)?;
        if channels.len() < 2 || *channels.last().unwrap() != 3 {
            return Err(err(
                "layer_channels",
                "must be ≥ 2 positive widths ending in 3".into(),
            ));
        }
        let ks = floats("kernel_size")?;
        if ks.len() != 3 {
            return Err(err("kernel_size", "must have 3 entries".into()));
        }
        let ks = whole("kernel_size", &ks, 64.0)?;
        let gravity = floats("gravity")?;
        if gravity.len() != 3 {
            return Err(err("gravity", "must have 3 entries".into()));
        }
        let mut g = [0f32; 3];
        for i in 0..3 {
            g[i] = to_f32(&format!("gravity[{i}]"), gravity[i])?;
        }
        Ok(Self {
            layer_channels: channels,
            kernel_size: [ks[0], ks[1], ks[2]],
            particle_radius: positive("particle_radius")?,
            radius_scale: positive("radius_scale")?,
            dt: positive("dt")?,
            gravity: g,
        })
    }
}

/// A network config field that is missing or out of range.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{field}` {problem}")]
pub struct ConfigError {
    pub field: String,
    pub problem: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_beyond_f32_are_refused_by_field() {
        let good = NetworkConfig::default().to_json();
        assert_eq!(
            NetworkConfig::from_json(&good).unwrap(),
            NetworkConfig::default()
        );
        for (field, value, named) in [
            (
                "particle_radius",
                serde_json::json!(1e39),
                "`particle_radius` is 1e39",
            ),
            ("dt", serde_json::json!(-1e300), "`dt` is -1e300"),
            (
                "radius_scale",
                serde_json::json!(1.5e39),
                "`radius_scale` is 1.5e39",
            ),
            (
                "gravity",
                serde_json::json!([0.0, 1e39, 0.0]),
                "`gravity[1]` is 1e39",
            ),
            (
                "kernel_size",
                serde_json::json!([4, 4.5, 4]),
                "`kernel_size` holds 4.5e0",
            ),
            (
                "layer_channels",
                serde_json::json!([32, 1e30, 3]),
                "`layer_channels` holds 1e30",
            ),
        ] {
            let mut v = good.clone();
            v[field] = value;
            let e = NetworkConfig::from_json(&v).unwrap_err();
            assert_eq!(e.field.split('[').next(), Some(field));
            assert!(e.to_string().contains(named), "{field}: {e}");
        }
    }
}
