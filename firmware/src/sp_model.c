/* The one translation unit that includes the generated model data (flash constants), and the
 * active-model pointer: the compiled-in model is the factory model, a model loaded from an image
 * (sp_image.h) replaces it while selected. sp_infer and INFO read the active model only through
 * sp_model_desc_get / sp_model_signature_get. */
#include "sp_image.h"
#include "sp_infer.h"
#include SP_MODEL_DATA_HEADER /* "sp_mlp.h", "sp_nns.h" or "sp_mlp_nns.h", named by the generated sp_model.h */
#include "sp_types.h"

#ifndef SPM_ALPHA_Q14
#define SPM_ALPHA_Q14 0u /* a factory model of one learner: no combination weight */
#endif

static const sp_loaded_model *active; /* NULL: the factory model */

const sp_model_desc *sp_model_desc_get(void) { return active != NULL ? &active->desc : &spm_model; }

uint16_t sp_model_alpha_get(void) { return active != NULL ? active->alpha_q14 : (uint16_t)SPM_ALPHA_Q14; }

const sp_model_signature *sp_model_signature_get(void) { return active != NULL ? &active->sig : &spm_signature; }

void sp_model_select(const sp_loaded_model *m) { active = m; }

const sp_loaded_model *sp_model_selected(void) { return active; }
