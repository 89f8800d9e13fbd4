// Loads a model through the installed <nemo/nemo.hpp> and encodes one template.
#include <cstdio>
#include <nemo/nemo.hpp>

int main(int argc, char** argv) {
    if (argc != 3) return 2;
    try {
        const nemo::Model model = nemo::Model::load(argv[1]);
        const nemo::Tensor image = nemo::image_to_tensor(nemo::load_image(argv[2]));
        const nemo::NemoObject obj = model.encode(std::span<const nemo::Tensor>(&image, 1), 16, 0);
        std::printf("%lld points of width %lld\n", (long long)obj.num_points(), (long long)obj.dim());
        return obj.num_points() == 16 ? 0 : 1;
    } catch (const nemo::Error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    }
}
