//! RMSprop and Adam with their state as tensors we own, because tch's optimizers cannot
//! save theirs and exact resumption needs it. The update rules are PyTorch's.

use crate::train::config::OptimizerKind;
use tch::Tensor;

pub struct Optimizer {
    kind: OptimizerKind,
    lr: f64,
    alpha: f64,
    eps: f64,
    beta1: f64,
    beta2: f64,
    weight_decay: f64,
    params: Vec<Tensor>,
    /// RMSprop: square_avg per parameter. Adam: exp_avg then exp_avg_sq per parameter.
    state: Vec<Tensor>,
    pub steps: i64,
}

pub struct OptimizerSettings {
    pub kind: OptimizerKind,
    pub lr: f64,
    pub alpha: f64,
    pub eps: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub weight_decay: f64,
}

impl Optimizer {
    pub fn new(s: OptimizerSettings, params: Vec<Tensor>) -> Optimizer {
        let copies = match s.kind {
            OptimizerKind::Rmsprop => 1,
            OptimizerKind::Adam => 2,
        };
        let state = (0..copies)
            .flat_map(|_| params.iter().map(|p| p.zeros_like()))
            .collect();
        Optimizer {
            kind: s.kind,
            lr: s.lr,
            alpha: s.alpha,
            eps: s.eps,
            beta1: s.beta1,
            beta2: s.beta2,
            weight_decay: s.weight_decay,
            params,
            state,
            steps: 0,
        }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Scale gradients so their global L2 norm is at most `max_norm` (PyTorch's
    /// clip_grad_norm_); returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let grads: Vec<Tensor> = self
            .params
            .iter()
            .map(|p| p.grad())
            .filter(|g| g.defined())
            .collect();
        let total: f64 = grads
            .iter()
            .map(|g| {
                g.pow_tensor_scalar(2)
                    .sum(tch::Kind::Double)
                    .double_value(&[])
            })
            .sum::<f64>()
            .sqrt();
        let coef = max_norm / (total + 1e-6);
        if coef < 1.0 {
            for mut g in grads {
                let _ = g.g_mul_scalar_(coef);
            }
        }
        total
    }

    pub fn step(&mut self) {
        self.steps += 1;
        let n = self.params.len();
        tch::no_grad(|| {
            for i in 0..n {
                let g = self.params[i].grad();
                if !g.defined() {
                    continue;
                }
                match self.kind {
                    OptimizerKind::Rmsprop => {
                        let sq = &mut self.state[i];
                        let _ = sq.g_mul_scalar_(self.alpha);
                        let _ = sq.g_add_(&(&g * &g * (1.0 - self.alpha)));
                        let denom = sq.sqrt() + self.eps;
                        let _ = self.params[i].g_sub_(&(&g / denom * self.lr));
                    }
                    OptimizerKind::Adam => {
                        if self.weight_decay > 0.0 {
                            let _ = self.params[i].g_mul_scalar_(1.0 - self.lr * self.weight_decay);
                        }
                        let (b1, b2) = (self.beta1, self.beta2);
                        {
                            let m = &mut self.state[i];
                            let _ = m.g_mul_scalar_(b1);
                            let _ = m.g_add_(&(&g * (1.0 - b1)));
                        }
                        {
                            let v = &mut self.state[n + i];
                            let _ = v.g_mul_scalar_(b2);
                            let _ = v.g_add_(&(&g * &g * (1.0 - b2)));
                        }
                        let t = self.steps as f64;
                        let bc1 = 1.0 - b1.powf(t);
                        let bc2 = 1.0 - b2.powf(t);
                        let denom = self.state[n + i].sqrt() / bc2.sqrt() + self.eps;
                        let update = &self.state[i] / denom * (self.lr / bc1);
                        let _ = self.params[i].g_sub_(&update);
                    }
                }
            }
        });
    }

    /// The optimizer's state tensors, for checkpoints.
    pub fn state_tensors(&self) -> &[Tensor] {
        &self.state
    }

    pub fn load_state(&mut self, tensors: &[Tensor], steps: i64) -> anyhow::Result<()> {
        anyhow::ensure!(
            tensors.len() == self.state.len(),
            "optimizer state has {} tensors, expected {}",
            tensors.len(),
            self.state.len()
        );
        tch::no_grad(|| {
            for (dst, src) in self.state.iter_mut().zip(tensors) {
                dst.copy_(src);
            }
        });
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(kind: OptimizerKind) -> OptimizerSettings {
        OptimizerSettings {
            kind,
            lr: 0.1,
            alpha: 0.99,
            eps: 1e-5,
            beta1: 0.9,
            beta2: 0.999,
            weight_decay: 0.0,
        }
    }

    #[test]
    fn rmsprop_matches_pytorch_by_hand() {
        let p = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
        let mut opt = Optimizer::new(settings(OptimizerKind::Rmsprop), vec![p.shallow_clone()]);
        // loss = p^2 -> g = 2; sq = 0.01 * 4 = 0.04; p -= 0.1 * 2 / (0.2 + 1e-5)
        (&p * &p).sum(tch::Kind::Float).backward();
        opt.step();
        let expected = 1.0 - 0.1 * 2.0 / (0.04f64.sqrt() + 1e-5);
        assert!((p.double_value(&[0]) - expected).abs() < 1e-6);
    }

    #[test]
    fn adam_first_step_is_lr_times_sign() {
        let p = Tensor::from_slice(&[1.0f32, -2.0]).set_requires_grad(true);
        let mut opt = Optimizer::new(settings(OptimizerKind::Adam), vec![p.shallow_clone()]);
        (&p * &p).sum(tch::Kind::Float).backward();
        opt.step();
        // With bias correction the first step is lr * g / (|g| + eps') = +-0.1.
        let v: Vec<f32> = Vec::try_from(&p).unwrap();
        assert!(
            (v[0] - 0.9).abs() < 1e-5 && (v[1] + 1.9).abs() < 1e-5,
            "{v:?}"
        );
    }

    #[test]
    fn clipping_scales_to_the_max_norm() {
        let p = Tensor::from_slice(&[3.0f32, 4.0]).set_requires_grad(true);
        let mut opt = Optimizer::new(settings(OptimizerKind::Rmsprop), vec![p.shallow_clone()]);
        // g = p (loss = |p|^2 / 2), |g| = 5.
        ((&p * &p).sum(tch::Kind::Float) * 0.5).backward();
        let norm = opt.clip_grad_norm(1.0);
        assert!((norm - 5.0).abs() < 1e-6);
        let g: Vec<f32> = Vec::try_from(p.grad()).unwrap();
        assert!((g[0] - 0.6).abs() < 1e-5 && (g[1] - 0.8).abs() < 1e-5);
    }
}
