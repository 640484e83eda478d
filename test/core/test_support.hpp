// Helpers shared by the core tests.
#pragma once

#include <gtest/gtest.h>

#include <string>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core::test {

/// Expects `f` to throw InputError whose message contains `needle`.
template <typename F>
void expectInputError(F f, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no InputError (expected one naming '" << needle << "')";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

}  // namespace bayes_stereo::core::test
