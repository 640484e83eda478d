#pragma once

#include <map>
#include <set>
#include <string>
#include <vector>

namespace bayes_stereo::core {

/// \brief Minimal `--flag value` / `--switch` parser shared by the command-line tools.
///
/// Unknown flags, missing values and unparsable numbers throw ConfigError naming the flag; the
/// tools print that one line and exit with code 2.
class CliArgs {
 public:
  /// `value_flags` take a value (repeatable); `switches` take none.
  CliArgs(int argc, char** argv, const std::set<std::string>& value_flags,
          const std::set<std::string>& switches);
  /// True when any argument is --help (checked before parsing, so --help works with any flags).
  static bool wantsHelp(int argc, char** argv);
  bool has(const std::string& flag) const;
  /// Last value of `flag`; ConfigError if it is required and absent.
  std::string str(const std::string& flag) const;
  std::string str(const std::string& flag, const std::string& fallback) const;
  std::vector<std::string> all(const std::string& flag) const;
  long long integer(const std::string& flag, long long fallback) const;
  double real(const std::string& flag, double fallback) const;
  /// Comma-separated integers ("1,8,50").
  std::vector<int> integers(const std::string& flag, const std::vector<int>& fallback) const;

 private:
  std::map<std::string, std::vector<std::string>> values_;
  std::set<std::string> switches_;
};

}  // namespace bayes_stereo::core
