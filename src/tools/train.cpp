// train: trains a (probabilistic) GC-Net on the synthetic generator with the paper's recipe.

#include <iostream>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/lab/training_session.hpp"
#include "bayes_stereo/runtime/error.hpp"

using namespace bayes_stereo::core;

namespace {

void usage() {
  std::cout
      << "train --variant gcnet|gcnet_aleatoric|probabilistic --preset fast|paper|tiny --out DIR\n"
         "      [--steps 20000] [--resume] [--seed 0] [--lr 1e-3] [--crop 256x128]\n"
         "      [--planned-examples N (KL / (N x crop pixels); default = --steps x world size x "
         "--batch)]\n"
         "      [--val-every 1000] [--val-count 20] [--checkpoint-minutes 5] [--log-every 50]\n"
         "      [--threads N] [--no-progress]\n"
         "  Bayesian knobs: [--kl-scale pixel|image] [--kl-weight 1]\n"
         "      [--prior-sigma 0.1] [--posterior-sigma-init 1e-3]\n"
         "  Recipe: [--lr-final LR (cosine decay from --decay-start to --steps)] [--decay-start "
         "STEP]\n"
         "      [--warmup N (linear lr warm-up after --init-from)] [--asym-jitter P] [--eraser P]\n"
         "      [--textureless 0.15 (flat layers)] [--camouflage 0 (scenes of flat layers in one "
         "colour)]\n"
         "      [--hints (SGBM-guided cost volume)] [--hint-dropout 0.2]\n"
         "      [--hint-corruption 0 (chance of one region of wrong hints, right GT)]\n"
         "  Warm start: [--init-from CKPT (weights and step count; fresh optimiser)] "
         "[--reset-posterior]\n"
         "  Data-parallel (c10d over Gloo, CPU): [--batch 1 (examples per step and rank)]\n"
         "      [--world-size N] [--rank R] [--master HOST:PORT (rank 0's address)]\n"
         "      [--dist-timeout 60 (s: a rank that dies or never joins stops the others)]\n"
         "      (else WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT; flags win). Rank 0 alone writes\n"
         "      --out; --resume reads --out on every rank (a shared folder). See\n"
         "      scripts/train_distributed.sh and docs/distributed.md.\n"
         "Ctrl-C writes a checkpoint and exits; --resume continues bit for bit.\n";
}

// Every flag is read and checked here, before any work: ConfigError names the flag.
TrainRunOptions readOptions(int argc, char** argv) {
  TrainRunOptions o;
  const CliArgs a(argc, argv,
                  unite(distributedFlagNames(), {"--batch",
                                                 "--variant",
                                                 "--preset",
                                                 "--out",
                                                 "--steps",
                                                 "--seed",
                                                 "--lr",
                                                 "--crop",
                                                 "--planned-examples",
                                                 "--val-every",
                                                 "--val-count",
                                                 "--checkpoint-minutes",
                                                 "--log-every",
                                                 "--threads",
                                                 "--kl-scale",
                                                 "--prior-sigma",
                                                 "--posterior-sigma-init",
                                                 "--lr-final",
                                                 "--decay-start",
                                                 "--warmup",
                                                 "--asym-jitter",
                                                 "--eraser",
                                                 "--textureless",
                                                 "--camouflage",
                                                 "--hint-corruption",
                                                 "--hint-dropout",
                                                 "--init-from",
                                                 "--kl-weight"}),
                  {"--resume", "--no-progress", "--hints", "--reset-posterior"});
  o.model = ModelOptions::fromPreset(a.str("--preset"), parseVariant(a.str("--variant")));
  o.model.prior_sigma = a.real("--prior-sigma", o.model.prior_sigma);
  o.model.posterior_sigma_init = a.real("--posterior-sigma-init", o.model.posterior_sigma_init);
  o.model.hints = a.has("--hints");
  o.train.kl_scale = parseKlScale(a.str("--kl-scale", "pixel"));
  o.train.kl_weight = a.real("--kl-weight", 1.0);
  o.train.lr_final = a.real("--lr-final", 0.0);
  o.train.decay_start = a.integer("--decay-start", 0);
  o.train.warmup_steps = a.integer("--warmup", 0);
  o.train.asymmetric_jitter = a.real("--asym-jitter", 0.0);
  o.train.eraser = a.real("--eraser", 0.0);
  o.train.textureless = a.real("--textureless", o.train.textureless);
  o.train.camouflage = a.real("--camouflage", o.train.camouflage);
  o.train.hint_corruption = a.real("--hint-corruption", 0.0);
  o.train.hint_dropout = a.real("--hint-dropout", 0.2);
  o.init_from = a.str("--init-from", "");
  o.reset_posterior = a.has("--reset-posterior");
  if (o.reset_posterior && o.init_from.empty())
    throw ConfigError("--reset-posterior needs --init-from");
  o.out_dir = a.str("--out");
  o.steps = a.integer("--steps", 20000);
  o.resume = a.has("--resume");
  o.train.seed = static_cast<std::uint64_t>(a.integer("--seed", 0));
  o.train.learning_rate = a.real("--lr", 1e-3);
  const cv::Size crop = parseSize("--crop", a.str("--crop", "256x128"), 32, 2048);
  o.train.crop_width = crop.width;
  o.train.crop_height = crop.height;
  o.distributed = readDistributedFlags(a);
  o.batch = static_cast<int>(a.integer("--batch", 1, 1, 4096));
  // The ELBO's KL is shared over the examples of the whole run: every rank's, every batch's.
  o.train.planned_examples =
      a.integer("--planned-examples", o.steps * o.distributed.world_size * o.batch);
  o.val_every = static_cast<int>(a.integer("--val-every", 1000));
  o.val_count = static_cast<int>(a.integer("--val-count", 20));
  o.checkpoint_minutes = a.real("--checkpoint-minutes", 5.0);
  o.log_every = static_cast<int>(a.integer("--log-every", 50));
  o.progress_bar = !a.has("--no-progress") && o.distributed.rank == 0;
  o.command = applyThreadsAndCommand(a, argc, argv);
  o.validate();
  return o;
}
}  // namespace

int main(int argc, char** argv) {
  return runToolMain(
      "train", argc, argv, usage,
      [&]() -> int {
        const TrainRunOptions o = readOptions(argc, argv);
        const long long done = runTraining(o, stopOnSignals());
        if (o.distributed.rank == 0)
          std::cout << "train: " << done << " steps, checkpoint in " << o.out_dir
                    << "/checkpoint.pt\n";
        return 0;
      },
      "lower --crop");
}
