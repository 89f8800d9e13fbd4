/* A user's C program on the installed <nemo/nemo.h> (tests/install/run.sh builds it with
 * gcc -std=c11): encode -> decode -> pose, the files written for run.sh to compare with
 * the CLI's.
 *   consumer_c WEIGHTS OUT_DIR NUM_POINTS FX,FY,CX,CY X0,Y0,X1,Y1 ROW QUERIES TEMPLATE...
 * QUERIES: comma-separated images. Writes OUT_DIR/object.nemo, OUT_DIR/outputs.safetensors
 * and prints the pose of row ROW as one line of JSON. */
#include <nemo/nemo.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_IMAGES 16

/* The library's messages, counted (nemo_log_set): a first load into an empty cache says
 * it packed the weights, once, at NEMO_LOG_INFO. */
static int infos = 0, others = 0;
static void on_log(nemo_log_level level, const char* text, void* user) {
    (void)user;
    if (level == NEMO_LOG_INFO && strncmp(text, "packed ", 7) == 0) ++infos;
    else ++others;
}

static int fail(const char* what, nemo_status s) {
    fprintf(stderr, "consumer_c: %s: %s (%s)\n", what, nemo_last_error(), nemo_status_name(s));
    return 1;
}

/* Loads comma-separated image paths into images[], returns how many or -1. */
static int load_images(char* list, nemo_image* images, float** pixels, int first) {
    int n = first;
    for (char* p = strtok(list, ","); p && n < MAX_IMAGES; p = strtok(NULL, ","), ++n) {
        int64_t h = 0, w = 0;
        if (nemo_image_load(p, &pixels[n], &h, &w) != NEMO_OK) return -1;
        images[n].data = pixels[n];
        images[n].height = h;
        images[n].width = w;
    }
    return n;
}

int main(int argc, char** argv) {
    if (argc < 9) {
        fprintf(stderr, "usage: consumer_c WEIGHTS OUT_DIR N K BOX ROW QUERIES TEMPLATE...\n");
        return 2;
    }
    char path[4096];
    nemo_intrinsics K;
    nemo_box box;
    if (sscanf(argv[4], "%lf,%lf,%lf,%lf", &K.fx, &K.fy, &K.cx, &K.cy) != 4 ||
        sscanf(argv[5], "%lf,%lf,%lf,%lf", &box.x0, &box.y0, &box.x1, &box.y1) != 4)
        return 2;
    const long row = strtol(argv[6], NULL, 10);

    nemo_image images[MAX_IMAGES];
    float* pixels[MAX_IMAGES] = {0};
    const int nq = load_images(argv[7], images, pixels, 0);
    if (nq < 1) return fail("queries", NEMO_ERROR_FAILED);
    int nt = nq;
    for (int i = 8; i < argc && nt < MAX_IMAGES; ++i) {
        nt = load_images(argv[i], images, pixels, nt);
        if (nt < 0) return fail("templates", NEMO_ERROR_FAILED);
    }

    nemo_model* model = NULL;
    nemo_load_options lo;
    nemo_load_options_init(&lo);
    lo.threads = 2;
    snprintf(path, sizeof path, "%s/cache", argv[2]);
    lo.cache_dir = path;
    nemo_log_set(on_log, NULL);
    nemo_status s = nemo_model_load(argv[1], &lo, &model);
    if (s != NEMO_OK) return fail("load", s);
    nemo_log_set(NULL, NULL);
    if (infos != 1 || others != 0) {
        fprintf(stderr, "consumer_c: %d packing notes and %d other messages, not 1 and 0\n", infos, others);
        return 1;
    }
    nemo_model_info info;
    nemo_model_info_init(&info);
    if ((s = nemo_model_get_info(model, &info)) != NEMO_OK) return fail("info", s);
    fprintf(stderr, "consumer_c: nemo %s, S=%lld, d=%lld, conf mode %s\n", nemo_version(),
            (long long)info.image_size, (long long)info.width, info.conf_mode);

    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    eo.num_points = strtol(argv[3], NULL, 10);
    eo.seed = 0;
    nemo_object* obj = NULL;
    if ((s = nemo_model_encode(model, images + nq, (size_t)(nt - nq), &eo, &obj)) != NEMO_OK)
        return fail("encode", s);
    snprintf(path, sizeof path, "%s/object.nemo", argv[2]);
    if ((s = nemo_object_save(obj, path)) != NEMO_OK) return fail("save", s);

    nemo_outputs* out = NULL;
    const nemo_object* objs[1] = {obj};
    if ((s = nemo_decode(model, objs, 1, images, (size_t)nq, NULL, &out)) != NEMO_OK)
        return fail("decode", s);
    snprintf(path, sizeof path, "%s/outputs.safetensors", argv[2]);
    if ((s = nemo_outputs_save(out, path)) != NEMO_OK) return fail("save outputs", s);
    nemo_array pts;
    if ((s = nemo_outputs_get(out, NEMO_MAP_PTS3D, &pts)) != NEMO_OK) return fail("pts3d", s);
    if (pts.rank != 4 || pts.shape[0] != nq || pts.shape[1] != info.image_size || pts.shape[3] != 3)
        return fail("pts3d shape", NEMO_ERROR_FAILED);

    /* The same rows through a stream, query i against its one NeMO, timed. */
    nemo_stream* stream = NULL;
    if ((s = nemo_stream_create(model, objs, 1, 0, &stream)) != NEMO_OK) return fail("stream", s);
    int64_t of[MAX_IMAGES] = {0};
    nemo_decode_timings t;
    nemo_decode_timings_init(&t);
    nemo_decode_options o;
    nemo_decode_options_init(&o);
    o.stream = stream;
    o.nemo_of = of;
    o.timings = &t;
    nemo_outputs* frame = NULL;
    if ((s = nemo_decode(NULL, NULL, 0, images, (size_t)nq, &o, &frame)) != NEMO_OK)
        return fail("stream decode", s);
    nemo_array again;
    if ((s = nemo_outputs_get(frame, NEMO_MAP_PTS3D, &again)) != NEMO_OK) return fail("pts3d", s);
    const size_t floats = (size_t)(pts.shape[0] * pts.shape[1] * pts.shape[2] * 3);
    if (memcmp(pts.data, again.data, floats * sizeof(float)) != 0 || t.threads != 2 || !(t.backbone_ms > 0))
        return fail("stream decode differs, or its timings", NEMO_ERROR_FAILED);
    nemo_outputs_free(frame);
    nemo_stream_free(stream);

    nemo_pose_params pp;
    if ((s = nemo_model_pose_params(model, &pp)) != NEMO_OK) return fail("pose params", s);
    nemo_pose pose;
    nemo_pose_init(&pose);
    if ((s = nemo_outputs_pose(out, row, &box, &K, &pp, &pose)) != NEMO_OK) return fail("pose", s);
    printf("{\"ok\": %s, \"valid_points\": %d, \"inlier_ratio\": %.17g, \"reason\": \"%s\", "
           "\"T\": [",
           pose.ok ? "true" : "false", pose.valid_points, pose.inlier_ratio, pose.reason);
    for (int i = 0; i < 16; ++i) printf("%s%.17g", i ? ", " : "", pose.T[i]);
    printf("]}\n");

    nemo_outputs_free(out);
    nemo_object_free(obj);
    nemo_model_free(model);
    for (int i = 0; i < nt; ++i) nemo_free(pixels[i]);
    return 0;
}
