/* The one translation unit that includes the generated model data (flash constants). */
#include "sp_infer.h"
#include SP_MODEL_DATA_HEADER /* "sp_mlp.h" or "sp_nns.h", named by the generated sp_model.h */
#include "sp_types.h"

const sp_model_desc *sp_model_desc_get(void) { return &spm_model; }

const sp_model_signature *sp_model_signature_get(void) { return &spm_signature; }
