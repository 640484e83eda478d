#pragma once

#include <stdexcept>
#include <string>

namespace bayes_stereo::core {

/// \brief Base of every exception the core throws. The message names the bad value or file.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// \brief An options struct holds a value outside its valid range (message: field and value).
class ConfigError : public Error {
 public:
  using Error::Error;
};

/// \brief A checkpoint cannot be read or does not match what the caller asked for.
class ModelLoadError : public Error {
 public:
  using Error::Error;
};

/// \brief An input image pair (or dataset file) cannot be processed.
class InputError : public Error {
 public:
  using Error::Error;
};

/// \brief The model failed on a valid input at run time (a forward threw, or returned maps of
/// the wrong type or size): the network or its weights are at fault, not the frame.
class ModelError : public Error {
 public:
  using Error::Error;
};

/// \brief The first line of `message`: LibTorch's errors append a 20-line C++ backtrace that
/// users must not see (tools print one line; the node logs one line per dropped frame).
inline std::string firstLine(const std::string& message) {
  const auto nl = message.find_first_of("\r\n");
  return nl == std::string::npos ? message : message.substr(0, nl);
}

}  // namespace bayes_stereo::core
