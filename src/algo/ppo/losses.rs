//! PPO's two gradient engines ([`super::GradEngine`]) for one minibatch: burn's autodiff of the
//! losses as tensor ops, and the host passes of [`crate::algo::kernels::cpu_ppo`].

use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use burn::tensor::activation::log_softmax;

use super::{MinibatchGrads, NetGrads, Ppo, Rollout};
use crate::algo::attention::EntityAttention;
use crate::algo::kernels::cpu_mlp::StackGrads;
use crate::algo::kernels::cpu_ppo::{PpoBatch, ppo_grads};
use crate::algo::kernels::host::{self, HostF32};
use crate::algo::mlp_or_attention::Nets;
use crate::algo::nets::StackedMlp;

impl Ppo {
    /// [`Ppo::minibatch_grads`] by burn's autodiff of the losses as tensor ops.
    pub(super) fn grads_autodiff(&self, mb: &Rollout) -> MinibatchGrads {
        let c = self.cfg.coefs_at(self.transitions);
        let ad = |t: &Tensor<3>| t.clone().autodiff();
        let mask = ad(&mb.mask);
        let count = mask.clone().sum().clamp_min(1.0);
        let masked_mean = |x: Tensor<3>| (x * mask.clone()).sum() / count.clone();
        // Advantages standardised over the rows that count (population deviation).
        let adv = ad(&mb.adv);
        let mean = masked_mean(adv.clone()).reshape([1, 1, 1]);
        let std = masked_mean((adv.clone() - mean.clone()).powi_scalar(2)).sqrt().reshape([1, 1, 1]);
        let adv = (adv - mean) / (std + 1e-8);
        let logp_all = log_softmax(self.actor.forward(ad(&mb.obs), self.layout), 2);
        let logp = logp_all.clone().gather(2, mb.actions.clone().autodiff());
        let ratio = (logp - ad(&mb.old_logp)).exp();
        let surrogate = (ratio.clone() * adv.clone()).min_pair(ratio.clamp(1.0 - c.clip, 1.0 + c.clip) * adv);
        let entropy = masked_mean((logp_all.clone().exp() * logp_all).sum_dim(2).neg());
        let actor_loss = masked_mean(surrogate).neg() - entropy.clone() * c.entropy_coef;
        let v = self.values(&self.critic, ad(&mb.critic_in));
        let targets = ad(&mb.targets);
        let huber = |e: Tensor<3>| {
            let quad = e.clone().powi_scalar(2) * 0.5;
            if c.huber_delta > 0.0 {
                let d = c.huber_delta;
                let far = e.clone().abs().greater_elem(d);
                quad.mask_where(far, (e.abs() - 0.5 * d) * d)
            } else {
                quad
            }
        };
        let plain = huber(targets.clone() - v.clone());
        let per_row = if c.value_clip > 0.0 {
            let old = ad(&mb.old_v);
            let v_clip = old.clone() + (v - old).clamp(-c.value_clip, c.value_clip);
            plain.max_pair(huber(targets - v_clip))
        } else {
            plain
        };
        let value_loss = masked_mean(per_row);
        let losses = Tensor::cat(
            vec![
                actor_loss.clone().without_autodiff(),
                value_loss.clone().without_autodiff(),
                entropy.without_autodiff(),
            ],
            0,
        );
        // Stacked MLPs' gradients per layer (what the host passes give), an attention network's
        // by parameter.
        let net_grads = |loss: Tensor<1>, net: &Nets<EntityAttention>| {
            let grads = GradientsParams::from_grads(loss.backward(), net);
            match net {
                Nets::Mlp(m) => NetGrads::Mlp(
                    m.layers
                        .iter()
                        .map(|l| {
                            let get = |id| grads.get::<3>(id).expect("every parameter has a gradient");
                            [get(l.weight.id), get(l.bias.id)]
                        })
                        .collect(),
                ),
                Nets::Attention(_) => NetGrads::Attention(grads),
            }
        };
        let actor = net_grads(actor_loss, &self.actor);
        let critic = net_grads(value_loss, &self.critic);
        MinibatchGrads { actor, critic, losses }
    }

    /// [`Ppo::minibatch_grads`] by the host passes.
    pub(super) fn grads_host(&mut self, mb: &Rollout) -> MinibatchGrads {
        let [n, b, _] = mb.obs.dims();
        let device = mb.obs.device();
        let grads = {
            let read = |t: &Tensor<3>| HostF32::of(t.clone());
            let (obs, critic_in) = (read(&mb.obs), read(&mb.critic_in));
            let actions = HostF32::of(mb.actions.clone().float());
            let (old_logp, adv, targets) = (read(&mb.old_logp), read(&mb.adv), read(&mb.targets));
            let (old_v, mask) = (read(&mb.old_v), read(&mb.mask));
            let batch = PpoBatch {
                n,
                rows: b,
                obs: obs.as_slice(),
                critic_in: critic_in.as_slice(),
                actions: actions.as_slice(),
                old_logp: old_logp.as_slice(),
                adv: adv.as_slice(),
                targets: targets.as_slice(),
                old_v: old_v.as_slice(),
                mask: mask.as_slice(),
            };
            // The parameters' host views end with this block, before an optimizer takes them.
            let (actor, critic) = (self.actor.mlp().host(), self.critic.mlp().host());
            let coefs = self.cfg.coefs_at(self.transitions);
            ppo_grads(&actor.params(), &critic.params(), &batch, &coefs, &mut self.workspace)
        };
        let tensors = |net: &StackedMlp, g: StackGrads| {
            net.layers
                .iter()
                .zip(g.weights)
                .zip(g.biases)
                .map(|((layer, w), b)| {
                    let [nets, d_in, d_out] = layer.weight.val().dims();
                    [host::tensor(w, [nets, d_in, d_out], &device), host::tensor(b, [nets, 1, d_out], &device)]
                })
                .collect()
        };
        MinibatchGrads {
            actor: NetGrads::Mlp(tensors(self.actor.mlp(), grads.actor)),
            critic: NetGrads::Mlp(tensors(self.critic.mlp(), grads.critic)),
            losses: host::tensor(vec![grads.actor_loss, grads.value_loss, grads.entropy], [3], &device),
        }
    }
}
