// core/error: messages stay printable whatever bytes a damaged file holds.
#include <catch2/catch.hpp>

#include "core/error.hpp"

TEST_CASE("printable: valid UTF-8 and printable ASCII pass, other bytes are escaped", "[core]") {
    REQUIRE(nemo::printable("plain ASCII ~!") == "plain ASCII ~!");
    REQUIRE(nemo::printable("caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80") == "caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x98\x80");
    REQUIRE(nemo::printable(std::string("a\0b\n\x7f", 5)) == "a\\x00b\\x0a\\x7f");
    // Truncated, overlong, surrogate and out-of-range sequences, and lone continuation bytes.
    REQUIRE(nemo::printable("\xc3") == "\\xc3");
    REQUIRE(nemo::printable("\xc0\xaf") == "\\xc0\\xaf");
    REQUIRE(nemo::printable("\xe0\x80\xaf") == "\\xe0\\x80\\xaf");
    REQUIRE(nemo::printable("\xed\xa0\x80") == "\\xed\\xa0\\x80");
    REQUIRE(nemo::printable("\xf4\x90\x80\x80") == "\\xf4\\x90\\x80\\x80");
    REQUIRE(nemo::printable("\x80x") == "\\x80x");
}
