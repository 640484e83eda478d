#include "bayes_stereo/core/cli_args.hpp"

#include <sstream>

#include "bayes_stereo/core/error.hpp"

namespace bayes_stereo::core {

CliArgs::CliArgs(int argc, char** argv, const std::set<std::string>& value_flags,
                 const std::set<std::string>& switches) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (switches.count(a)) {
      switches_.insert(a);
    } else if (value_flags.count(a)) {
      if (i + 1 >= argc) throw ConfigError("flag " + a + " needs a value");
      values_[a].push_back(argv[++i]);
    } else {
      throw ConfigError("unknown argument '" + a + "' (see --help)");
    }
  }
}

bool CliArgs::wantsHelp(int argc, char** argv) {
  for (int i = 1; i < argc; ++i)
    if (std::string(argv[i]) == "--help") return true;
  return false;
}

bool CliArgs::has(const std::string& flag) const {
  return switches_.count(flag) || values_.count(flag);
}

std::string CliArgs::str(const std::string& flag) const {
  auto it = values_.find(flag);
  if (it == values_.end()) throw ConfigError("missing required flag " + flag);
  return it->second.back();
}

std::string CliArgs::str(const std::string& flag, const std::string& fallback) const {
  auto it = values_.find(flag);
  return it == values_.end() ? fallback : it->second.back();
}

std::vector<std::string> CliArgs::all(const std::string& flag) const {
  auto it = values_.find(flag);
  return it == values_.end() ? std::vector<std::string>{} : it->second;
}

long long CliArgs::integer(const std::string& flag, long long fallback) const {
  if (!values_.count(flag)) return fallback;
  const std::string v = str(flag);
  size_t used = 0;
  long long out = 0;
  try {
    out = std::stoll(v, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != v.size() || v.empty()) throw ConfigError(flag + " " + v + ": not an integer");
  return out;
}

double CliArgs::real(const std::string& flag, double fallback) const {
  if (!values_.count(flag)) return fallback;
  const std::string v = str(flag);
  size_t used = 0;
  double out = 0;
  try {
    out = std::stod(v, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != v.size() || v.empty()) throw ConfigError(flag + " " + v + ": not a number");
  return out;
}

std::vector<int> CliArgs::integers(const std::string& flag,
                                   const std::vector<int>& fallback) const {
  if (!values_.count(flag)) return fallback;
  std::vector<int> out;
  std::stringstream ss(str(flag));
  std::string item;
  while (std::getline(ss, item, ',')) {
    size_t used = 0;
    int v = 0;
    try {
      v = std::stoi(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != item.size() || item.empty())
      throw ConfigError(flag + " " + str(flag) + ": '" + item + "' is not an integer");
    out.push_back(v);
  }
  return out;
}

}  // namespace bayes_stereo::core
