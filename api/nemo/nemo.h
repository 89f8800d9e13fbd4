/* nemo.cpp's C API: #include <nemo/nemo.h> (C11 or C++; link nemo::nemo or
 * `pkg-config --cflags --libs nemo`).
 *
 *   nemo_model* m;  nemo_object* obj;  nemo_outputs* out;  nemo_pose pose;
 *   if (nemo_model_load("model.safetensors", NULL, &m) != NEMO_OK)
 *       fprintf(stderr, "%s\n", nemo_last_error());
 *   nemo_encode_options eo;  nemo_encode_options_init(&eo);  eo.num_points = 1500;
 *   nemo_model_encode(m, templates, 3, &eo, &obj);         // nemo_image: RGB floats in [0,1]
 *   const nemo_object* objs[1] = {obj};
 *   nemo_decode(m, objs, 1, &query, 1, NULL, &out);        // maps [rows, S, S(, 3)]
 *   nemo_pose_params pp;  nemo_model_pose_params(m, &pp);  nemo_pose_init(&pose);
 *   nemo_outputs_pose(out, 0, &box, &K, &pp, &pose);       // pose.ok, pose.T (4x4)
 *   nemo_outputs_free(out);  nemo_object_free(obj);  nemo_model_free(m);
 *
 * Conventions. Every function that can fail returns a nemo_status; on failure the
 * message is nemo_last_error() (per thread, valid until that thread's next failing call)
 * and the out-parameters are untouched. No exception leaves the library, and null
 * handles or handles of another kind, null pointers, bad sizes and non-finite numbers are
 * errors, not crashes.
 * Handles are opaque; each *_free accepts NULL. A handle may be used from several threads
 * at once for reading (encode, decode, pose on one model), never while it is freed.
 * Structs whose first field is `struct_size` can grow: fill them with their *_init
 * function (which sets struct_size = sizeof), then change the fields you need.
 * Arrays are row-major float32, shapes in brackets; images are RGB [H, W, 3] in [0, 1]. */
#ifndef NEMO_NEMO_H
#define NEMO_NEMO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define NEMO_VERSION_MAJOR 0
#define NEMO_VERSION_MINOR 1
#define NEMO_VERSION_PATCH 0

/* "MAJOR.MINOR.PATCH" of the library linked in (compare with the macros above). */
const char* nemo_version(void);

/* ---- status ------------------------------------------------------------------------ */

typedef enum nemo_status {
    NEMO_OK = 0,
    NEMO_ERROR_ARGUMENT = 1,    /* null or freed handle, null pointer, bad size, NaN, ... */
    NEMO_ERROR_FAILED = 2,      /* the engine refused: unreadable or malformed file, NeMO of
                                   other weights, shapes the model does not take, ... */
    NEMO_ERROR_UNSUPPORTED = 3, /* built without OpenCV: pose and detect are not there */
    NEMO_ERROR_OUT_OF_MEMORY = 4,
    NEMO_ERROR_INTERNAL = 5
} nemo_status;

/* The message of this thread's last failed call ("" if none); names the file, tensor or
 * argument at fault (and, for NEMO_ERROR_ARGUMENT, the function). */
const char* nemo_last_error(void);
/* "ok", "argument", "failed", "unsupported", "out of memory", "internal". */
const char* nemo_status_name(nemo_status status);
/* Releases what the library allocated for the caller (nemo_image_load's pixels). */
void nemo_free(void* p);

/* ---- messages ------------------------------------------------------------------------ */

typedef enum nemo_log_level {
    NEMO_LOG_INFO = 0,    /* what a user should know: a first load packed and cached the weights */
    NEMO_LOG_WARNING = 1, /* something was skipped: a cached copy could not be used or written */
    NEMO_LOG_ERROR = 2
} nemo_log_level;
/* Receives one message: text without prefix or newline, valid during the call. */
typedef void (*nemo_log_callback)(nemo_log_level level, const char* text, void* user);
/* Routes every message the library would print to callback, with `user` (process-wide;
 * called on the thread that logs, possibly on several threads at once). NULL restores the
 * default: one line "nemo-cpp: <text>" on stderr. A message being delivered on another
 * thread while this is called may still reach the previous callback. Errors are never
 * logged: they are the failing call's status and nemo_last_error(). */
void nemo_log_set(nemo_log_callback callback, void* user);

/* ---- handles and small structs ------------------------------------------------------ */

typedef struct nemo_model nemo_model;     /* loaded weights */
typedef struct nemo_object nemo_object;   /* a NeMO (neural memory object) */
typedef struct nemo_outputs nemo_outputs; /* decoded maps, one row per query */
typedef struct nemo_stream nemo_stream;   /* NeMOs projected once for many frames */
typedef struct nemo_detection nemo_detection;

/* An RGB float image [height, width, 3] in [0, 1], borrowed for the call. */
typedef struct nemo_image {
    const float* data;
    int64_t height, width;
} nemo_image;

/* Reads a PNG, JPEG or BMP file into *rgb (RGB [h, w, 3] in [0, 1]; free with nemo_free). */
nemo_status nemo_image_load(const char* path, float** rgb, int64_t* height, int64_t* width);
/* Reads a 16-bit single-channel PNG (a depth camera's, BOP's) into *depth [h, w] as
 * raw * scale (scale: metres per unit, e.g. 0.001); 0 = no measurement. Free with nemo_free. */
nemo_status nemo_depth_load(const char* path, double scale, float** depth, int64_t* height,
                            int64_t* width);
/* Reads the tensor "sample_points" [n, 3] of a safetensors file (what `nemo-cpp encode
 * --points` takes) into *points; free with nemo_free. */
nemo_status nemo_sample_points_load(const char* path, float** points, int64_t* n);

/* Bytes nemo_file_fingerprint writes, its terminating NUL included. */
#define NEMO_FINGERPRINT_SIZE 17
/* The fingerprint of a safetensors file (16 hex digits over its header and data; what a NeMO
 * records of weights without a checkpoint_id), into buf of `size` bytes (at least
 * NEMO_FINGERPRINT_SIZE). Reads the whole file. */
nemo_status nemo_file_fingerprint(const char* path, char* buf, size_t size);

/* The official package's model input (nemolib.utils load_image, image_to_tensor,
 * center_crop): the 8-bit image, or a square of it, resized to side x side by Pillow's
 * Image.resize(BICUBIC), then / 255. With side = the model's image_size its own transform
 * passes the image unchanged, so these pixels give the official package's numbers (an
 * image given whole is resized and cropped in float instead: `nemo-cpp --resize model`). */
typedef enum nemo_official_crop {
    NEMO_OFFICIAL_WHOLE = 0,  /* load_image, image_to_tensor: the whole image, stretched */
    NEMO_OFFICIAL_CENTRE = 1, /* a frame: center_crop's square of the shorter side, at
                                 offsets ((w - s) / 2, (h - s) / 2) rounded down */
    NEMO_OFFICIAL_BOX = 2     /* the box below, black where it leaves the image */
} nemo_official_crop;

typedef struct nemo_official_options {
    size_t struct_size;
    nemo_official_crop crop;          /* NEMO_OFFICIAL_WHOLE */
    int64_t box_x0, box_y0, box_side; /* NEMO_OFFICIAL_BOX: [x0, x0 + side) x [y0, y0 + side) */
} nemo_official_options;
void nemo_official_options_init(nemo_official_options* options);

/* 8-bit RGB pixels [height, width, 3] (a decoded frame) -> *rgb, RGB [side, side, 3] in
 * [0, 1] (free with nemo_free). options may be NULL (the whole image). */
nemo_status nemo_image_official(const uint8_t* pixels, int64_t height, int64_t width,
                                int64_t side, const nemo_official_options* options, float** rgb);
/* The same of a PNG, JPEG or BMP file, decoded as nemo_image_load does. */
nemo_status nemo_image_load_official(const char* path, int64_t side,
                                     const nemo_official_options* options, float** rgb);

/* Pinhole intrinsics in pixels. */
typedef struct nemo_intrinsics {
    double fx, fy, cx, cy;
} nemo_intrinsics;

/* Box in image pixels, [x0, x1) x [y0, y1); square where a crop box is meant. */
typedef struct nemo_box {
    double x0, y0, x1, y1;
} nemo_box;

/* p -> scale * R p + t, R a rotation, row-major. */
typedef struct nemo_similarity {
    float rotation[9];
    float translation[3];
    float scale;
} nemo_similarity;

/* A read-only view of an array the library owns; valid while its handle lives. */
typedef struct nemo_array {
    const float* data;
    int rank;
    int64_t shape[4];
} nemo_array;

/* ---- model --------------------------------------------------------------------------- */

typedef enum nemo_precision {
    NEMO_PRECISION_DEFAULT = -1, /* f32, or the precision a pre-packed file was packed with */
    NEMO_PRECISION_F32 = 0,      /* PyTorch's results */
    NEMO_PRECISION_BF16 = 1,     /* bf16 products: faster where the CPU has them, less exact */
    /* 8-bit weight products (int8 weights per output channel, activations per row, int32
     * sums): faster on CPUs with 8-bit dot products (VNNI, Arm dotprod), less exact; the
     * products with no int8 form (convolutions, the DPT head, attention) run as in bf16. Measure it: `nemo-cpp compare-precision`. */
    NEMO_PRECISION_INT8 = 2
} nemo_precision;

typedef struct nemo_load_options {
    size_t struct_size;
    nemo_precision precision; /* NEMO_PRECISION_DEFAULT */
    int threads;              /* threads of this model's calls; 0 (default) = all cores */
    /* The packing cache: a plain weights file is packed once, on its first load, into a
     * pre-packed copy there, which later loads map (same numbers, faster load). 1
     * (default) on, 0 off. A copy that cannot be used or written is a warning (see
     * nemo_log_set) and a load without it. */
    int cache;
    /* Its directory; NULL (default): $NEMO_CACHE_DIR, else $XDG_CACHE_HOME/nemo-cpp, else
     * ~/.cache/nemo-cpp ("off" in either: no cache). */
    const char* cache_dir;
} nemo_load_options;
void nemo_load_options_init(nemo_load_options* options);

/* Loads a weights file (.safetensors, our format, or a pre-packed one of `nemo-cpp pack`).
 * options may be NULL (defaults). Every problem of the file is in one message. */
nemo_status nemo_model_load(const char* path, const nemo_load_options* options,
                            nemo_model** model);
/* Writes a pre-packed copy of the weights file `path` to `out_path`, atomically (nothing
 * there on failure): what loading computes, so that loading the copy maps it instead
 * (`nemo-cpp pack`). options: precision (the copy's; default f32) and threads as for
 * nemo_model_load; cache is not used. A pre-packed `path` is refused. */
nemo_status nemo_model_pack(const char* path, const nemo_load_options* options,
                            const char* out_path);
void nemo_model_free(nemo_model* model);
/* The thread count of this model's later calls (0 = all cores), and of its streams' (a
 * stream reads it at each decode, also after the model is freed); each call applies it on
 * its calling thread only, so two models may run with different counts at once. */
nemo_status nemo_model_set_threads(nemo_model* model, int threads);

typedef struct nemo_model_info {
    size_t struct_size;
    int64_t image_size;        /* S: query crops are S x S, maps S x S */
    int64_t token_grid;        /* g = S / patch */
    int64_t width;             /* d: the NeMO feature width */
    nemo_precision precision;  /* f32, bf16 or int8 */
    int threads;               /* as set (0 = all cores) */
    const char* path;          /* strings below live as long as the model */
    const char* identity;      /* what NeMOs encoded with it record (model_identity) */
    const char* config_json;   /* the checkpoint config, as the file's metadata holds it */
    const char* conf_mode;     /* the confidence mode: "exp", "tanh", ... */
    double conf_min, conf_max; /* its range parameters */
    int64_t patch;             /* P: the ViT's patch side */
    int64_t vit_width;         /* D: the ViT's width (d after backbone_out) */
} nemo_model_info;
void nemo_model_info_init(nemo_model_info* info);
nemo_status nemo_model_get_info(const nemo_model* model, nemo_model_info* info);

/* ---- files (any of the library's safetensors files) ----------------------------------- */

typedef struct nemo_file nemo_file; /* a file's validated header; the data is not read */

nemo_status nemo_file_open(const char* path, nemo_file** file);
void nemo_file_free(nemo_file* file);
/* The metadata value of `key` ("format": "nemo-model", "nemo-object", "nemo-outputs"); NULL
 * when absent (or a bad handle). Lives as long as the handle. */
const char* nemo_file_metadata(const nemo_file* file, const char* key);
size_t nemo_file_tensor_count(const nemo_file* file); /* 0 for a bad handle */

#define NEMO_MAX_RANK 8
typedef struct nemo_tensor_info {
    size_t struct_size;
    const char* name;  /* strings live as long as the handle */
    const char* dtype; /* "F32", "F16", "BF16", "I8" (an int8 pre-packed file's panels) */
    int rank;
    int64_t shape[NEMO_MAX_RANK];
} nemo_tensor_info;
void nemo_tensor_info_init(nemo_tensor_info* info);
/* Tensor i in the order of the file's data area. */
nemo_status nemo_file_tensor(const nemo_file* file, size_t i, nemo_tensor_info* info);

/* What a weights file (format "nemo-model") says of its model, from the header alone, by
 * key, as text (*value lives as long as the handle):
 *   "identity"          what NeMOs encoded with it record, described: "checkpoint:<id>",
 *                       the file fingerprint, or a pre-packed file's source's
 *   "parameters"        the checkpoint's parameter count (a pre-packed file's folded tensors
 *                       included, its packed parts not)
 *   "prepacked"         "1" for a file of `nemo-cpp pack`, else "0"
 *   "packed_precision"  its panels' precision, "f32", "bf16" or "int8" ("f32" when not
 *                       pre-packed)
 *   "packed_version"    the pack format this library writes
 *   "width", "patch"    d (the point encoder's output) and the ViT patch, from tensor shapes
 *   "config"            the checkpoint config as the engine reads it: a JSON object of every
 *                       field it uses, named as in hyper_parameters.config
 * Fails for a file of another format, a malformed config or checkpoint_id, an unknown key. */
nemo_status nemo_file_model_value(const nemo_file* file, const char* key, const char** value);

/* ---- NeMO objects ---------------------------------------------------------------------- */

typedef enum nemo_object_tensor {
    NEMO_SURFACE_POINTS = 0,      /* [n, 3] */
    NEMO_FEATURES_3D = 1,         /* [n, d] */
    NEMO_FEATURES_3D_UPDATED = 2, /* [n, d], what the decoder attends to */
    NEMO_SAMPLE_POINTS = 3,       /* [n, 3] */
    NEMO_DISTANCES = 4,           /* [n, 1] */
    NEMO_GRADIENTS = 5,           /* [n, 3], unit length */
    NEMO_OBJECT_TENSOR_COUNT = 6
} nemo_object_tensor;
/* The tensor's name in a .nemo file ("surface_points", ...); NULL when out of range. */
const char* nemo_object_tensor_name(nemo_object_tensor which);

typedef struct nemo_encode_options {
    size_t struct_size;
    int64_t num_points;          /* n points uniform in [-1, 1]^3 ... */
    uint64_t seed;               /* ... from this seed (default 0) */
    const float* sample_points;  /* or these [num_sample_points, 3] (then num_points = 0) */
    int64_t num_sample_points;
} nemo_encode_options;
void nemo_encode_options_init(nemo_encode_options* options);

/* Templates: count images of any size (the first is the anchor), through the model's own
 * preprocessing (resize, centre crop, normalize). */
nemo_status nemo_model_encode(const nemo_model* model, const nemo_image* templates, size_t count,
                              const nemo_encode_options* options, nemo_object** nemo);

/* A NeMO from its six arrays (copied), e.g. one computed elsewhere. */
typedef struct nemo_object_arrays {
    size_t struct_size;
    int64_t num_points, width;   /* n, d */
    const float* data[NEMO_OBJECT_TENSOR_COUNT]; /* indexed by nemo_object_tensor */
    const char* model_identity;  /* the encoding model's identity ("" if unknown) */
    int num_templates, image_size;
} nemo_object_arrays;
void nemo_object_arrays_init(nemo_object_arrays* arrays);
nemo_status nemo_object_create(const nemo_object_arrays* arrays, nemo_object** nemo);

/* .nemo files (safetensors, format "nemo-object"); save writes atomically. */
nemo_status nemo_object_load(const char* path, nemo_object** nemo);
nemo_status nemo_object_save(const nemo_object* nemo, const char* path);
void nemo_object_free(nemo_object* nemo);

nemo_status nemo_object_get(const nemo_object* nemo, nemo_object_tensor which, nemo_array* out);

typedef struct nemo_object_info {
    size_t struct_size;
    int64_t num_points, width;
    int num_templates, image_size;
    const char* model_identity;   /* lives as long as the NeMO */
    int has_mesh_to_nemo;         /* encoded from a CAD model: p_nemo = s R p_mesh + t */
    nemo_similarity mesh_to_nemo;
} nemo_object_info;
void nemo_object_info_init(nemo_object_info* info);
nemo_status nemo_object_get_info(const nemo_object* nemo, nemo_object_info* info);
/* Records the mesh-to-NeMO similarity (metadata "mesh_to_nemo"); NULL removes it. */
nemo_status nemo_object_set_mesh_to_nemo(nemo_object* nemo, const nemo_similarity* mesh_to_nemo);

/* The model's point encoder: points [n, 3] -> features out [n, d] (caller's buffer of
 * n * d floats). */
nemo_status nemo_model_point_encoder(const nemo_model* model, const float* points, int64_t n,
                                     float* out);
/* The ViT's last-layer tokens after its final norm, the class token dropped (the official
 * extract_feature, before backbone_out): images already preprocessed as the model's input,
 * normalized [count, side, side, 3] channels last with side a multiple of the patch ->
 * out [count, g, g, D] (g = side / patch, D = vit_width; the caller's count * g * g * D
 * floats). */
nemo_status nemo_model_vit_tokens(const nemo_model* model, const float* images, int64_t count,
                                  int64_t side, float* out);
/* A copy of the NeMO with features_3d_updated = features_3d + point_encoder(surface_points).
 * `force` (here and below): accept a NeMO encoded with other weights. */
nemo_status nemo_model_update_nemo(const nemo_model* model, const nemo_object* nemo, int force,
                                   nemo_object** out);
/* Points moved by T (gradients rotated, distances scaled), features_3d_updated recomputed. */
nemo_status nemo_model_transform(const nemo_model* model, const nemo_object* nemo,
                                 const nemo_similarity* T, int force, nemo_object** out);
/* The union of NeMOs of one object and anchor, in order. */
nemo_status nemo_model_concat(const nemo_model* model, const nemo_object* const* nemos,
                              size_t count, int force, nemo_object** out);

/* ---- decoding ---------------------------------------------------------------------------- */

typedef enum nemo_map {
    NEMO_MAP_PTS3D = 0,             /* [rows, S, S, 3], NeMO coordinates */
    NEMO_MAP_CONF = 1,              /* [rows, S, S] */
    NEMO_MAP_DEPTH_SCALED = 2,      /* [rows, S, S] */
    NEMO_MAP_DEPTH_SCALED_CONF = 3, /* [rows, S, S] */
    NEMO_MAP_MASK = 4,              /* [rows, S, S] modal mask probability */
    NEMO_MAP_MASK_FULL = 5,         /* [rows, S, S] amodal mask probability */
    NEMO_MAP_COUNT = 6
} nemo_map;
/* The map's name in an outputs file ("pts3d", "conf", ...); NULL when out of range. */
const char* nemo_map_name(nemo_map which);

/* Milliseconds one decode spent in each stage. */
typedef struct nemo_decode_timings {
    size_t struct_size;
    double preprocess_ms; /* queries -> the model's normalized S x S inputs */
    double backbone_ms;   /* the ViT and backbone_out, once per query */
    double tokens_ms;     /* the token decoder against the NeMOs (their K/V projections too,
                             unless a stream holds them) */
    double head_ms;       /* the DPT (or linear) head and its postprocess */
    int threads;          /* the threads it ran on: the model's count at the call (0: all cores) */
} nemo_decode_timings;
void nemo_decode_timings_init(nemo_decode_timings* timings);

typedef struct nemo_decode_options {
    size_t struct_size;
    /* 1: accept NeMOs encoded with other weights (0: an error). A stream's NeMOs were
     * checked when it was made (nemo_stream_create's force), so 0 with a stream. */
    int force;
    /* NULL (default): every query against every NeMO, row k * num_queries + q for NeMO k
     * and query q. Else num_queries indices: query i against NeMO nemo_of[i] alone, row i
     * (objects cropped each around its own box). */
    const int64_t* nemo_of;
    /* NULL (default), or a stream: decode against its NeMOs, projected once when it was
     * made (then nemos is NULL and num_nemos 0, and model is NULL or the stream's). */
    const nemo_stream* stream;
    /* NULL (default), or filled with this call's time by stage (init it first). */
    nemo_decode_timings* timings;
} nemo_decode_options;
void nemo_decode_options_init(nemo_decode_options* options);

/* The decode call: queries (any size, preprocessed by the model) against NeMOs, in one
 * batch; each NeMO's K/V are projected once and the backbone runs once per query. options
 * may be NULL (the defaults). Runs on the model's thread count at the time of the call. */
nemo_status nemo_decode(const nemo_model* model, const nemo_object* const* nemos,
                        size_t num_nemos, const nemo_image* queries, size_t num_queries,
                        const nemo_decode_options* options, nemo_outputs** outputs);
nemo_status nemo_outputs_get(const nemo_outputs* outputs, nemo_map which, nemo_array* out);
/* rows and S. */
nemo_status nemo_outputs_size(const nemo_outputs* outputs, int64_t* rows, int64_t* side);
/* Outputs files (safetensors, format "nemo-outputs", the model's identity and conf mode
 * in the metadata), as `nemo-cpp decode` writes; save writes atomically. */
nemo_status nemo_outputs_save(const nemo_outputs* outputs, const char* path);
nemo_status nemo_outputs_load(const char* path, nemo_outputs** outputs);
void nemo_outputs_free(nemo_outputs* outputs);

/* ---- pose (needs OpenCV: NEMO_ERROR_UNSUPPORTED otherwise) ------------------------------ */

typedef struct nemo_pose_params {
    size_t struct_size;
    double conf_threshold;     /* pixels with conf > this take part (see nemo_model_pose_params) */
    int min_points;            /* 256: confident pixels needed */
    int ransac_iterations;     /* 500 */
    double reprojection_error; /* 6: RANSAC inlier threshold, pixels of the crop camera */
    double ransac_confidence;  /* 0.99999 */
    double min_inlier_ratio;   /* 0.3: inliers / confident pixels */
    double nemo_scale;         /* 1: NeMO units -> the result's units */
} nemo_pose_params;
/* The paper's values (conf_threshold 0.1). */
void nemo_pose_params_init(nemo_pose_params* params);
/* The same with the conf threshold of the model's (or the outputs') confidence mode: 1.2
 * for "tanh" in [1, 2] (the published demo), else 0.1. */
nemo_status nemo_model_pose_params(const nemo_model* model, nemo_pose_params* params);
nemo_status nemo_outputs_pose_params(const nemo_outputs* outputs, nemo_pose_params* params);

typedef struct nemo_pose {
    size_t struct_size;
    int ok;
    double T[16];        /* object-to-camera, row-major 4x4; identity unless ok */
    double inlier_ratio; /* inliers / valid_points */
    int valid_points;    /* pixels with conf > threshold */
    int inliers;
    char reason[256];    /* why not ok; "" when ok */
} nemo_pose;
void nemo_pose_init(nemo_pose* pose);

/* PnP (SQPnP + RANSAC) on row `row` of decoded maps. box: the square crop box the row was
 * decoded from, in the camera image; K: the camera's intrinsics. A pose that is not found
 * is NEMO_OK with pose->ok = 0 and a reason; bad arguments are errors. */
nemo_status nemo_outputs_pose(const nemo_outputs* outputs, int64_t row, const nemo_box* box,
                              const nemo_intrinsics* K, const nemo_pose_params* params,
                              nemo_pose* pose);
/* The same on maps given as arrays: pts3d [S, S, 3], conf [S, S]. */
nemo_status nemo_pose_estimate(const float* pts3d, const float* conf, int64_t side,
                               const nemo_box* box, const nemo_intrinsics* K,
                               const nemo_pose_params* params, nemo_pose* pose);
/* The square box, in image pixels, that preprocessing cuts from a height x width image (a
 * query decoded whole was decoded from this box). */
nemo_status nemo_model_crop_box(const nemo_model* model, int64_t height, int64_t width,
                                nemo_box* box);

/* ---- detection (needs OpenCV) --------------------------------------------------------- */

#define NEMO_MAX_WINDOW_DIVISORS 8

typedef struct nemo_detect_params {
    size_t struct_size;
    int window_divisors[NEMO_MAX_WINDOW_DIVISORS]; /* window sides min(H, W) / d: {1, 2} */
    int num_window_divisors;
    int stride_divisor;    /* 3: stride = side / 3 */
    int batch_size;        /* 8 windows per decode */
    double mask_threshold; /* 0.5 */
    int min_area;          /* 1024: smaller components are dropped */
    int drop_border;       /* 1: drop components touching the image border */
    /* Called after each decoded batch, on the calling thread; may be NULL. */
    void (*progress)(int done, int total, void* user);
    void* user;
} nemo_detect_params;
void nemo_detect_params_init(nemo_detect_params* params);

/* How the calls that decode crops and run PnP on them (a pose per detected instance, a
 * reconstruction's views) do it (nemo_pose_options_init: NULLs, 0). */
typedef struct nemo_pose_options {
    size_t struct_size;
    const nemo_intrinsics* K;       /* the camera's (a reconstruction without: no poses) */
    const nemo_pose_params* params; /* NULL: the model's defaults (nemo_model_pose_params) */
    int force;                      /* 1: accept a NeMO encoded with other weights */
} nemo_pose_options;
void nemo_pose_options_init(nemo_pose_options* options);

/* Sliding windows over the whole image decoded against the NeMO; instances by score. */
nemo_status nemo_model_detect(const nemo_model* model, const nemo_object* nemo,
                              const nemo_image* image, const nemo_detect_params* params,
                              int force, nemo_detection** detection);
/* How many windows nemo_model_detect decodes for a height x width image (params NULL: the
 * defaults), e.g. to report progress. */
nemo_status nemo_detect_window_count(int64_t height, int64_t width,
                                     const nemo_detect_params* params, size_t* count);
void nemo_detection_free(nemo_detection* detection);

typedef enum nemo_detection_map {
    NEMO_DETECTION_AMODAL_CONF = 0, /* [H, W] fused confidences */
    NEMO_DETECTION_MODAL_CONF = 1,
    NEMO_DETECTION_AMODAL_MASK = 2, /* [H, W] fused 0/1 masks */
    NEMO_DETECTION_MODAL_MASK = 3
} nemo_detection_map;
nemo_status nemo_detection_get(const nemo_detection* detection, nemo_detection_map which,
                               nemo_array* out);
size_t nemo_detection_count(const nemo_detection* detection); /* 0 for a bad handle */

typedef struct nemo_instance {
    size_t struct_size;
    nemo_box box;       /* bounding box of the component (integers) */
    nemo_box pose_box;  /* the square crop box around it that pose estimation uses */
    int area;           /* pixels */
    double score;       /* mean fused amodal confidence */
    nemo_array amodal;  /* [H, W] 1 on the component */
    nemo_array modal;   /* [H, W] fused modal mask inside the box */
} nemo_instance;
void nemo_instance_init(nemo_instance* instance);
nemo_status nemo_detection_instance(const nemo_detection* detection, size_t i,
                                    nemo_instance* instance);
/* A pose per instance (crop around pose_box, decode, PnP) of the image the detection was
 * made from: poses[count]; options->K is required. `maps`, if not NULL, receives the
 * decoded crops (row i = instance i; pts3d, conf, mask and mask_full). */
nemo_status nemo_model_detection_poses(const nemo_model* model, const nemo_object* nemo,
                                       const nemo_image* image, const nemo_detection* detection,
                                       const nemo_pose_options* options, nemo_pose* poses,
                                       nemo_outputs** maps);

/* ---- reconstruction, ICP with depth, alignment (need OpenCV) ---------------------------- */

typedef struct nemo_reconstruction nemo_reconstruction;

/* Decodes `count` views (images of any size, through the model's preprocessing) in one batch
 * and fuses the confident pointmap pixels (conf > params->conf_threshold, times
 * params->nemo_scale; non-finite ones skipped), coloured by the crop the model saw, into one
 * cloud in the NeMO frame, view by view in row-major pixel order. With options->K, each view
 * also gets its camera pose by PnP; boxes[i] is then the square box in the camera image that
 * view i was cut from (NULL: the box preprocessing cuts, nemo_model_crop_box). K NULL (or
 * options NULL): no poses (each view's pose has ok = 0) and boxes are not read. */
nemo_status nemo_model_reconstruct(const nemo_model* model, const nemo_object* nemo,
                                   const nemo_image* views, size_t count, const nemo_box* boxes,
                                   const nemo_pose_options* options,
                                   nemo_reconstruction** reconstruction);
void nemo_reconstruction_free(nemo_reconstruction* reconstruction);
/* The cloud: xyz [n, 3] (a view valid while the handle lives) and, if rgb is not NULL, its
 * colours [n, 3] bytes round(255 * clamp(crop, 0, 1)) the same way. */
nemo_status nemo_reconstruction_points(const nemo_reconstruction* reconstruction, nemo_array* xyz,
                                       const uint8_t** rgb);
size_t nemo_reconstruction_view_count(const nemo_reconstruction* reconstruction); /* 0: bad handle */
/* View i's camera pose (object-to-camera; not ok without K) and the points it added. */
nemo_status nemo_reconstruction_view(const nemo_reconstruction* reconstruction, size_t i,
                                     nemo_pose* pose, int64_t* points);

/* A depth image [height, width] in metres (0 or non-finite = no measurement), borrowed for
 * the call, registered to the camera image the boxes are in. */
typedef struct nemo_depth {
    const float* data;
    int64_t height, width;
} nemo_depth;

typedef enum nemo_icp_source {
    NEMO_ICP_SOURCE_NEMO = 0,    /* the NeMO's surface points, front-most per image cell */
    NEMO_ICP_SOURCE_POINTMAP = 1 /* the crop's confident pointmap pixels (3x3 medians) */
} nemo_icp_source;

typedef struct nemo_icp_params {
    size_t struct_size;
    nemo_icp_source source;     /* NEMO_ICP_SOURCE_NEMO */
    int estimate_scale;         /* 1: similarity (the NeMO's unit is not metric); 0: rigid */
    int max_iterations;         /* 30 */
    int min_correspondences;    /* 30: fewer source points meeting depth: no refinement */
    double min_inlier_fraction; /* 0.3: inliers / correspondences at the end */
    double max_scale_change;    /* 1.5: the fitted scale lies in [1/x, x] */
    int normal_radius;          /* 2: depth normals from a (2r+1)^2 window */
} nemo_icp_params;
void nemo_icp_params_init(nemo_icp_params* params);

typedef struct nemo_icp_result {
    size_t struct_size;
    int ok;
    double T[16];         /* refined object-to-camera, row-major; the PnP pose unless ok */
    double scale;         /* metric object points = scale * source points (1 when rigid) */
    int target_points;    /* depth pixels in the crop's modal mask with a surface normal */
    int correspondences;  /* source points projecting onto such a pixel (last step) */
    int inliers;          /* correspondences within the robust cut-off */
    double inlier_rmse;   /* point-to-plane RMS over the inliers, depth units */
    int iterations;
    char reason[256];     /* why not ok; "" when ok */
} nemo_icp_result;
void nemo_icp_result_init(nemo_icp_result* result);

/* What an ICP refinement reads besides the maps (nemo_refine_input_init: zeros, NULLs). */
typedef struct nemo_refine_input {
    size_t struct_size;
    nemo_box box;                   /* the square box the row was decoded along */
    nemo_intrinsics K;              /* the camera's */
    const nemo_pose* pnp;           /* the PnP pose to refine */
    nemo_depth depth;               /* registered to the camera image */
    /* The source points of NEMO_ICP_SOURCE_NEMO (unused with the pointmap source): with
     * nemo_outputs_refine_pose the NeMO the row was decoded with, with nemo_pose_refine
     * points [num_points, 3]. */
    const nemo_object* nemo;
    const float* points;
    int64_t num_points;
    const nemo_pose_params* params; /* the PnP parameters of pnp (conf threshold, nemo_scale) */
    const nemo_icp_params* icp;     /* NULL: nemo_icp_params_init's */
} nemo_refine_input;
void nemo_refine_input_init(nemo_refine_input* input);

/* Refines a PnP pose of row `row` with depth by robust point-to-plane ICP against the depth
 * pixels inside the row's modal mask (`nemo-cpp pose --depth`). A PnP pose that is not ok,
 * or depth that does not fit, is NEMO_OK with result->ok = 0. */
nemo_status nemo_outputs_refine_pose(const nemo_outputs* outputs, int64_t row,
                                     const nemo_refine_input* input, nemo_icp_result* result);
/* The same on maps given as arrays: pts3d [S, S, 3], conf and mask [S, S]. */
nemo_status nemo_pose_refine(const float* pts3d, const float* conf, const float* mask,
                             int64_t side, const nemo_refine_input* input,
                             nemo_icp_result* result);

/* Alignment of the NeMO frame with a ground-truth object frame (the paper's supplementary
 * Algorithm 1, for evaluation): T^_i = [R_i R, s (R_i t + t_i)] fitted to ground truth. */
typedef struct nemo_align_params {
    size_t struct_size;
    int k;                      /* 5: templates fitted, those whose proposals fit best */
    int iterations;             /* 3000 Adam steps */
    double learning_rate;       /* 1e-2 */
    double huber_delta;         /* 1 */
    double translation_divisor; /* 10: BOP millimetres to centimetres */
} nemo_align_params;
void nemo_align_params_init(nemo_align_params* params);

typedef struct nemo_alignment {
    size_t struct_size;
    double scale;
    double r[3];  /* axis-angle of R */
    double R[9];  /* row-major */
    double t[3];  /* offset, NeMO units */
    double loss;  /* the best loss reached */
    int num_used; /* templates fitted (their indices in `used` of nemo_align_poses) */
} nemo_alignment;
void nemo_alignment_init(nemo_alignment* alignment);

/* Fits the alignment to `count` pairs of object-to-camera poses (row-major 4x4 each, 16 *
 * count doubles) of the same templates. used, if not NULL, receives the indices of the
 * templates fitted (count ints at most; alignment->num_used of them). */
nemo_status nemo_align_poses(const double* T_est, const double* T_gt, size_t count,
                             const nemo_align_params* params, nemo_alignment* alignment,
                             int* used);
/* The corrected pose of an estimate: T = [R_est R, s (R_est t + t_est)]. */
nemo_status nemo_alignment_apply(const nemo_alignment* alignment, const double T_est[16],
                                 double T[16]);
/* The mesh-to-camera pose of a NeMO encoded from a CAD model (nemo_object_info's
 * mesh_to_nemo) from T, a pose found with params.nemo_scale = 1 / mesh_to_nemo.scale (NeMO
 * units as mesh units): [R Rm | R tm / s + t], translation in mesh units. A NeMO without
 * mesh_to_nemo is an error. */
nemo_status nemo_object_mesh_pose(const nemo_object* nemo, const double T[16], double mesh_T[16]);
/* Rodrigues: an axis-angle vector (radians) -> row-major rotation. */
nemo_status nemo_axis_angle_to_rotation(const double r[3], double R[9]);

/* ---- streams (a video, a camera) ------------------------------------------------------- */

/* Checks the NeMOs and projects each one's K/V once, for every later frame. */
nemo_status nemo_stream_create(const nemo_model* model, const nemo_object* const* nemos,
                               size_t count, int force, nemo_stream** stream);
void nemo_stream_free(nemo_stream* stream);
/* Frames decode through nemo_decode with options.stream. */

/* ---- crops, the model's view, clouds, rotations: what a client program needs beside ----
 * ---- the model (the CLI's own needs, issue 39) ---------------------------------------- */

/* The square [x0, x0 + side) x [y0, y0 + side) of an image, in float, black where it
 * leaves the image -> out [side, side, 3] (side * side * 3 floats, the caller's): the cut
 * `nemo-cpp --resize model` decodes for a box (the model's transform then resizes it). */
nemo_status nemo_image_crop(const nemo_image* image, int64_t x0, int64_t y0, int64_t side,
                            float* out);
/* The S x S image the model sees of `image` (its own transform: the shorter side resized
 * to S, antialiased bicubic, the centre cropped; not normalized) -> out [S, S, 3] (S the
 * model's image_size; an S x S image comes back unchanged), e.g. to draw maps over it. */
nemo_status nemo_model_view(const nemo_model* model, const nemo_image* image, float* out);
/* n points xyz [n, 3] coloured rgb [n, 3] as a PLY file, binary little-endian (ascii 0) or
 * ASCII, written atomically (needs OpenCV, as geometry/ does). */
nemo_status nemo_points_save_ply(const char* path, const float* xyz, const uint8_t* rgb,
                                 int64_t n, int ascii);
/* NEMO_OK when R (row-major 3x3) is a rotation (|R R^T - I| < 1e-4, det R > 0); else
 * NEMO_ERROR_FAILED, the message "<what> is not a rotation (...)". */
nemo_status nemo_rotation_check(const double R[9], const char* what);

/* ---- RGB-D tracking (issue 40): the next crop from the last pose, PnP and ICP per frame - */

typedef struct nemo_pose_box_params {
    size_t struct_size;
    double nemo_scale; /* 1: NeMO units -> the pose's units (the pose's nemo_pose_params) */
    double margin;     /* 0.2: the points' box grows by this share of its longer side, each side */
    double min_side;   /* 16: pixels; a smaller box is not found */
} nemo_pose_box_params;
void nemo_pose_box_params_init(nemo_pose_box_params* params);

typedef struct nemo_predicted_box {
    size_t struct_size;
    int found;
    nemo_box box;     /* square, integer corners; inside the image where it fits */
    char reason[128]; /* why not found; "" when found */
} nemo_predicted_box;
void nemo_predicted_box_init(nemo_predicted_box* box);

/* The square crop box of the next frame from an accepted pose: the NeMO's surface points
 * (times params->nemo_scale) projected with K at `pose`, their bounding box cut to the
 * height x width image and grown by the margin, made square as detection's pose_box is
 * (nemo_instance). Not found (NEMO_OK, box->found = 0, a reason): the pose is not ok, a point
 * lies at or behind the camera plane, no point projects into the image, or the box is
 * smaller than min_side. params NULL: the defaults. */
nemo_status nemo_object_pose_box(const nemo_object* nemo, const nemo_pose* pose,
                                 const nemo_intrinsics* K, int64_t height, int64_t width,
                                 const nemo_pose_box_params* params, nemo_predicted_box* box);

/* Milliseconds one nemo_outputs_poses call spent in PnP and in ICP. */
typedef struct nemo_poses_timings {
    size_t struct_size;
    double pnp_ms, icp_ms;
} nemo_poses_timings;
void nemo_poses_timings_init(nemo_poses_timings* timings);

/* What nemo_outputs_poses reads: rows 0 .. count - 1 of decoded maps (a stream's or a
 * model's), each with the square box it was decoded from and its NeMO. */
typedef struct nemo_poses_input {
    size_t struct_size;
    const nemo_box* boxes;           /* [count] */
    size_t count;
    const nemo_object* const* nemos; /* the NeMOs decoded against (ICP's NeMO source) */
    size_t num_nemos;
    const int64_t* nemo_of;          /* NULL: row k is NeMO k's; else row i is NeMO nemo_of[i]'s */
    nemo_intrinsics K;
    nemo_depth depth;                /* data NULL: PnP only */
    const nemo_pose_params* params;  /* NULL: the outputs' defaults (nemo_outputs_pose_params) */
    const nemo_icp_params* icp;      /* NULL: the defaults */
    nemo_poses_timings* timings;     /* NULL; or filled */
    double* row_ms;                  /* NULL; or [count]: each row's PnP and ICP milliseconds */
} nemo_poses_input;
void nemo_poses_input_init(nemo_poses_input* input);

/* One frame's poses: PnP on each row (nemo_outputs_pose) into pnp[count] and, with depth,
 * each refined by ICP against it as nemo_outputs_refine_pose does (the row's NeMO for
 * NEMO_ICP_SOURCE_NEMO) into icp[count] (may be NULL without depth): icp[i].ok = 0 with a
 * reason where there is no refinement (no PnP pose, no depth in the mask, ...). ICP's cost
 * is bounded: icp->max_iterations steps over at most the NeMO's points (or the crop's S x S
 * pixels) against the depth pixels inside the box. */
nemo_status nemo_outputs_poses(const nemo_outputs* outputs, const nemo_poses_input* input,
                               nemo_pose* pnp, nemo_icp_result* icp);

#ifdef __cplusplus
}
#endif

#endif /* NEMO_NEMO_H */
