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

}  // namespace bayes_stereo::core
