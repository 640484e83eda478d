#pragma once
// A value as operator<< writes it, for the lab's error messages (internal to the lab library,
// not installed): doubles shortest ("0.5"), cv::Size as "[W x H]".

#include <sstream>
#include <string>

namespace bayes_stereo::core {

template <typename T>
std::string toText(const T& v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

}  // namespace bayes_stereo::core
