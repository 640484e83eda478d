// adapt: self-supervised fine-tuning of a checkpoint on unlabeled rectified real pairs
// (photometric reconstruction + SGBM proxy labels + the KL term), resumable.

#include <filesystem>
#include <iostream>

#include "bag_reader.hpp"  // --bag (the ROS tools' reader: rosbag, image_geometry)
#include "bayes_stereo/lab/adaptation.hpp"
#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/distributed.hpp"
#include "bayes_stereo/runtime/error.hpp"

using namespace bayes_stereo::core;

namespace {

void usage() {
  std::cout
      << "adapt --model IN.pt --out DIR (--pairs LEFT_DIR,RIGHT_DIR | --euroc MAV0_DIR |\n"
         "      --bag FILE)... [--bag-ns /stereo] [--bag-every 1] [--bag-max 2000]\n"
         "      [--steps 2000 (adaptation steps)] [--resume] [--lr 1e-4] [--warmup 100]\n"
         "      [--lr-final LR --decay-start N (cosine decay to LR from the run's N-th step)]\n"
         "      [--photometric 1.0] [--proxy 1.0] [--synthetic-every 2 (0 = real pairs only)]\n"
         "      [--proxy-l1 (proxy term on the disparity only; sigma from the synthetic steps)]\n"
         "      [--proxy-agree PX (proxy term only where it is within PX of the network; 0 = "
         "all)]\n"
         "      [--scale-range 0.5,1.0] [--crop 256x128] [--euroc-every 1] [--seed 0]\n"
         "      [--planned-examples 20000] [--kl-scale pixel|image] [--hint-dropout 0.2]\n"
         "      [--hint-corruption 0 (synthetic steps: chance of one region of wrong hints)]\n"
         "      [--asym-jitter P] [--eraser P] [--checkpoint-minutes 5] [--log-every 50]\n"
         "      [--textureless 0.15] [--camouflage 0] (scene mix of the synthetic steps)\n"
         "      [--threads N] [--no-progress]\n"
         "      [--refine-blocks N (add a fresh residual refinement of N blocks, 1-8)]\n"
         "      [--refine-only (train the refinement alone; the rest stays frozen)]\n"
         "      [--anchor-to-start (KL to the --model's posterior, not to N(0, s^2))]\n"
         "      [--freeze-batch-norm (batch norms keep their running statistics)]\n"
         "  Data-parallel (c10d over Gloo, CPU): [--batch 1 (examples per step and rank)]\n"
         "      [--world-size N] [--rank R] [--master HOST:PORT (rank 0's address)]\n"
         "      [--dist-timeout 60 (s: a rank that dies or never joins stops the others)]\n"
         "      (else WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT; flags win). Every rank reads\n"
         "      the same --pairs/--euroc and draws its own examples; rank 0 alone writes --out;\n"
         "      --resume reads --out on every rank (a shared folder). One machine:\n"
         "      scripts/train_distributed.sh --tool adapt N [adapt flags]; N machines: on each\n"
         "      adapt [flags] --world-size N --rank R --master 10.0.0.1:29500 (distributed.md)\n"
         "Pairs of a --pairs folder pair are matched by file name. --bag: the left/right pairs\n"
         "with equal stamps under --bag-ns: image_rect_color or image_rect (the node's input),\n"
         "else image_raw + camera_info, rectified as image_proc would (a raw driver's bag);\n"
         "every --bag-every-th pair, at most --bag-max per bag (held in memory).\n"
         "Ctrl-C writes a checkpoint and exits; --resume continues.\n";
}

// --scale-range MIN,MAX: two numbers in [0, 2] (validate() then wants 0.05 < MIN <= MAX).
std::pair<double, double> readScaleRange(const CliArgs& a) {
  const std::string flag = "--scale-range";
  const auto v = a.reals(flag, {0.5, 1.0}, 0.0, 2.0);
  if (v.size() != 2) throw ConfigError(flag + " " + a.str(flag) + ": expected MIN,MAX");
  return {v[0], v[1]};
}

// The pairs of each --bag into o.pairs; their description appended to desc.
void readBagSources(const CliArgs& a, AdaptRunOptions& o, std::string& desc) {
  bayes_stereo::BagPairOptions bo;
  bo.ns = a.str("--bag-ns", "/stereo");
  bo.every = a.integer("--bag-every", 1, 1, 1'000'000);
  bo.max_pairs = a.integer("--bag-max", 2000, 1, 1'000'000);
  for (const auto& path : a.all("--bag")) {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec))
      throw InputError("--bag '" + path + "' does not exist or is not a file");
    bayes_stereo::BagTopics used;
    const auto n = bayes_stereo::forEachBagPair(
        path, bo,
        [&](const bayes_stereo::BagStereoPair& p) {
          if (p.left.size() != p.right.size())
            throw InputError("--bag '" + path + "': pair " + std::to_string(p.index) +
                             " has views of different sizes");
          o.pairs.push_back({path + "/" + std::to_string(p.index), p.left, p.right});
          return true;
        },
        &used);
    desc += (desc.empty() ? "" : ", ") + path + " (" + std::to_string(n) + " pairs of " +
            used.left + ", " + used.right + (used.raw ? ", rectified with camera_info" : "") + ")";
  }
}

// The --pairs, --euroc and --bag sources into o.pairs and o.data_description (InputError names
// the one that cannot be read).
void readSources(const CliArgs& a, AdaptRunOptions& o) {
  const int every = static_cast<int>(a.integer("--euroc-every", 1, 1, 1'000'000));
  std::string desc;
  for (const auto& spec : a.all("--pairs")) {
    const auto c = spec.find(',');
    if (c == std::string::npos) throw ConfigError("--pairs " + spec + ": expected LEFT,RIGHT");
    const std::string left = spec.substr(0, c), right = spec.substr(c + 1);
    auto pairs = readPairFolders(left, right, left);
    desc += (desc.empty() ? "" : ", ") + left + " (" + std::to_string(pairs.size()) + " pairs)";
    for (auto& p : pairs) o.pairs.push_back(std::move(p));
  }
  for (const auto& dir : a.all("--euroc")) {
    auto pairs = readEuroc(dir, eurocRectification(dir), every);
    desc += (desc.empty() ? "" : ", ") + dir + " (" + std::to_string(pairs.size()) +
            " frames, rectified from sensor.yaml)";
    for (auto& p : pairs) o.pairs.push_back(std::move(p));
  }
  readBagSources(a, o, desc);
  if (o.pairs.empty()) throw ConfigError("give at least one --pairs, --euroc or --bag source");
  o.data_description = desc;
}

// The schedule, the KL scaling and the augmentation of the synthetic steps (o.train).
void readTrainFlags(const CliArgs& a, AdaptRunOptions& o) {
  o.train.learning_rate = a.real("--lr", 1e-4);
  o.train.warmup_steps = a.integer("--warmup", 100);
  o.train.lr_final = a.real("--lr-final", 0.0);
  o.train.decay_start = a.integer("--decay-start", 0);
  o.train.seed = static_cast<std::uint64_t>(a.integer("--seed", 0));
  o.train.planned_examples = a.integer("--planned-examples", 20000);
  o.train.kl_scale = parseKlScale(a.str("--kl-scale", "pixel"));
  o.train.hint_dropout = a.real("--hint-dropout", 0.2);
  o.train.asymmetric_jitter = a.real("--asym-jitter", 0.0);
  o.train.eraser = a.real("--eraser", 0.0);
  o.train.textureless = a.real("--textureless", o.train.textureless);
  o.train.camouflage = a.real("--camouflage", o.train.camouflage);
  o.train.hint_corruption = a.real("--hint-corruption", 0.0);
  const cv::Size crop = parseSize("--crop", a.str("--crop", "256x128"), 32, 2048);
  o.train.crop_width = crop.width;
  o.train.crop_height = crop.height;
  o.train.refine_only = a.has("--refine-only");
  o.train.freeze_batch_norm = a.has("--freeze-batch-norm");
}

// Every flag is read and checked here, before any work: ConfigError names the flag, InputError
// the --pairs or --euroc source that cannot be read.
AdaptRunOptions readOptions(int argc, char** argv) {
  AdaptRunOptions o;
  const CliArgs a(argc, argv,
                  unite(distributedFlagNames(), {"--model",
                                                 "--out",
                                                 "--pairs",
                                                 "--euroc",
                                                 "--euroc-every",
                                                 "--bag",
                                                 "--bag-ns",
                                                 "--bag-every",
                                                 "--bag-max",
                                                 "--steps",
                                                 "--lr",
                                                 "--warmup",
                                                 "--lr-final",
                                                 "--decay-start",
                                                 "--photometric",
                                                 "--proxy",
                                                 "--synthetic-every",
                                                 "--scale-range",
                                                 "--crop",
                                                 "--seed",
                                                 "--planned-examples",
                                                 "--kl-scale",
                                                 "--hint-dropout",
                                                 "--asym-jitter",
                                                 "--eraser",
                                                 "--textureless",
                                                 "--camouflage",
                                                 "--hint-corruption",
                                                 "--checkpoint-minutes",
                                                 "--log-every",
                                                 "--threads",
                                                 "--refine-blocks",
                                                 "--batch",
                                                 "--proxy-agree"}),
                  {"--resume", "--no-progress", "--refine-only", "--proxy-l1", "--anchor-to-start",
                   "--freeze-batch-norm"});
  o.init = a.str("--model");
  o.out_dir = a.str("--out");
  o.steps = a.integer("--steps", 2000);
  o.resume = a.has("--resume");
  readTrainFlags(a, o);
  o.photometric_weight = a.real("--photometric", 1.0);
  o.proxy_weight = a.real("--proxy", 1.0);
  o.proxy_l1 = a.has("--proxy-l1");
  o.anchor_to_start = a.has("--anchor-to-start");
  o.proxy_agreement = a.real("--proxy-agree", 0.0);
  o.synthetic_every = static_cast<int>(a.integer("--synthetic-every", 2));
  std::tie(o.min_scale, o.max_scale) = readScaleRange(a);
  o.checkpoint_minutes = a.real("--checkpoint-minutes", 5.0);
  o.log_every = static_cast<int>(a.integer("--log-every", 50));
  o.refine_blocks = static_cast<int>(a.integer("--refine-blocks", 0));
  o.batch = static_cast<int>(a.integer("--batch", 1, 1, 4096));
  o.distributed = readDistributedFlags(a);
  o.progress_bar = !a.has("--no-progress") && o.distributed.rank == 0;
  o.command = applyThreadsAndCommand(a, argc, argv);
  readSources(a, o);
  o.validate();
  return o;
}
}  // namespace

int main(int argc, char** argv) {
  return runToolMain(
      "adapt", argc, argv, usage,
      [&]() -> int {
        const AdaptRunOptions o = readOptions(argc, argv);
        const long long done = runAdaptation(o, stopOnSignals());
        if (o.distributed.rank == 0)
          std::cout << "adapt: " << done << " steps, checkpoint in " << o.out_dir
                    << "/checkpoint.pt\n";
        return 0;
      },
      "lower --crop");
}
