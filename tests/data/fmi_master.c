/* A small FMI 2.0 Co-Simulation master for the win64 test: loads an FMU binary (a .so with dlopen,
 * a .dll with LoadLibrary, so the same source runs natively and, cross-compiled with mingw-w64,
 * under wine), steps it and prints the chosen outputs at every communication point with 17 digits.
 *
 *   fmi_master LIBRARY GUID STEP_S STEPS OUT_VRS [IN_VRS INPUT_ROWS HOLD_STEPS]
 *
 * OUT_VRS and IN_VRS are comma-separated value references; INPUT_ROWS is "a,b,c;d,e,f;..." (one row
 * per HOLD_STEPS steps, held, the last row to the end): piecewise-constant inputs, so master and FMU
 * compute the same thing on every platform without a math library call in the master.
 * Exit code 0, or 1 with a message when a call does not return fmi2OK. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#if defined(_WIN32)
#include <windows.h>
#define LOAD(path) ((void *)LoadLibraryA(path))
#define SYMBOL(lib, name) ((void *)GetProcAddress((HMODULE)(lib), name))
#else
#include <dlfcn.h>
#define LOAD(path) dlopen(path, RTLD_NOW | RTLD_LOCAL)
#define SYMBOL(lib, name) dlsym(lib, name)
#endif
#include "fmi2Functions.h"

#define MAX_VARS 64

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    fprintf(stderr, "[%s %d %s] %s\n", instance ? instance : "?", (int)status, category ? category : "?",
            message ? message : "");
}

static int parse_list(const char *text, fmi2ValueReference *out) {
    int n = 0;
    const char *p = text;
    while (*p && n < MAX_VARS) {
        out[n++] = (fmi2ValueReference)strtoul(p, (char **)&p, 10);
        if (*p == ',') ++p;
    }
    return n;
}

static void *need(void *lib, const char *name) {
    void *f = SYMBOL(lib, name);
    if (!f) {
        fprintf(stderr, "fmi_master: %s not exported\n", name);
        exit(1);
    }
    return f;
}

#define CHECK(call, what)                                          \
    do {                                                           \
        if ((call) != fmi2OK) {                                    \
            fprintf(stderr, "fmi_master: %s failed\n", what);      \
            return 1;                                              \
        }                                                          \
    } while (0)

int main(int argc, char **argv) {
    if (argc != 6 && argc != 9) {
        fprintf(stderr, "usage: fmi_master LIBRARY GUID STEP_S STEPS OUT_VRS [IN_VRS INPUT_ROWS HOLD_STEPS]\n");
        return 2;
    }
    void *lib = LOAD(argv[1]);
    if (!lib) {
        fprintf(stderr, "fmi_master: cannot load %s\n", argv[1]);
        return 1;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)need(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup = (fmi2SetupExperimentTYPE *)need(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)need(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *leave = (fmi2ExitInitializationModeTYPE *)need(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)need(lib, "fmi2SetReal");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)need(lib, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)need(lib, "fmi2DoStep");
    fmi2TerminateTYPE *terminate = (fmi2TerminateTYPE *)need(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance = (fmi2FreeInstanceTYPE *)need(lib, "fmi2FreeInstance");

    double step = atof(argv[3]);
    long steps = atol(argv[4]);
    fmi2ValueReference out[MAX_VARS], in[MAX_VARS];
    int n_out = parse_list(argv[5], out), n_in = 0, n_rows = 0, hold = 1;
    static double rows[256][MAX_VARS];
    if (argc == 9) {
        n_in = parse_list(argv[6], in);
        hold = atoi(argv[8]);
        const char *p = argv[7];
        while (*p && n_rows < 256) {
            for (int i = 0; i < n_in; ++i) {
                rows[n_rows][i] = strtod(p, (char **)&p);
                if (*p == ',') ++p;
            }
            ++n_rows;
            if (*p == ';') ++p;
        }
    }
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("master", fmi2CoSimulation, argv[2], "", &callbacks, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fmi_master: fmi2Instantiate failed\n");
        return 1;
    }
    double stop = step * (double)steps;
    CHECK(setup(c, fmi2False, 0.0, 0.0, fmi2True, stop), "fmi2SetupExperiment");
    CHECK(enter(c), "fmi2EnterInitializationMode");
    if (n_rows) CHECK(set_real(c, in, (size_t)n_in, rows[0]), "fmi2SetReal");
    CHECK(leave(c), "fmi2ExitInitializationMode");
    double y[MAX_VARS];
    for (long k = 0; k <= steps; ++k) {
        double t = step * (double)k;
        CHECK(get_real(c, out, (size_t)n_out, y), "fmi2GetReal");
        printf("%.17g", t);
        for (int i = 0; i < n_out; ++i) printf(" %.17g", y[i]);
        printf("\n");
        if (k == steps) break;
        if (n_rows) {
            long row = k / hold < n_rows ? k / hold : n_rows - 1;
            CHECK(set_real(c, in, (size_t)n_in, rows[row]), "fmi2SetReal");
        }
        CHECK(do_step(c, t, step, fmi2True), "fmi2DoStep");
    }
    CHECK(terminate(c), "fmi2Terminate");
    free_instance(c);
    return 0;
}
