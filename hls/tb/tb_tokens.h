/* tb_tokens.h — the testbenches' reader of whitespace-separated golden-vector files: words,
 * integers and C99 hex floats (strtod reads them back bit for bit). Testbench code only. */
#ifndef TB_TOKENS_H
#define TB_TOKENS_H

#include <cctype>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

namespace tb {

struct FormatError {
    std::string what;
};

class Tokens {
  public:
    explicit Tokens(const char *path) : path_(path) {
        std::ifstream f(path, std::ios::binary);
        if (!f)
            throw FormatError{std::string("cannot open ") + path};
        std::stringstream ss;
        ss << f.rdbuf();
        text_ = ss.str();
    }
    bool done() {
        skip();
        return pos_ >= text_.size();
    }
    std::string word() {
        skip();
        if (pos_ >= text_.size())
            throw FormatError{path_ + ": unexpected end of file"};
        const size_t start = pos_;
        while (pos_ < text_.size() && !isspace((unsigned char)text_[pos_]))
            ++pos_;
        return text_.substr(start, pos_ - start);
    }
    void expect(const char *w) {
        const std::string got = word();
        if (got != w)
            throw FormatError{path_ + ": expected '" + w + "', got '" + got + "'"};
    }
    long long integer() {
        const std::string w = word();
        char *end = nullptr;
        const long long v = strtoll(w.c_str(), &end, 10);
        if (w.empty() || *end != '\0')
            throw FormatError{path_ + ": expected an integer, got '" + w + "'"};
        return v;
    }
    double real() { /* C99 hex floats (Python float.hex()), nan, inf */
        const std::string w = word();
        char *end = nullptr;
        const double v = strtod(w.c_str(), &end);
        if (w.empty() || *end != '\0')
            throw FormatError{path_ + ": expected a float, got '" + w + "'"};
        return v;
    }
    const std::string &path() const { return path_; }

  private:
    void skip() {
        while (pos_ < text_.size() && isspace((unsigned char)text_[pos_]))
            ++pos_;
    }
    std::string path_, text_;
    size_t pos_ = 0;
};

}  // namespace tb

#endif  // TB_TOKENS_H
