/* A small FMI 2.0 co-simulation master in C: the MK plant and controller, Gauss-Seidel or Jacobi.
 *
 * Compiled at test time (tests/test_c_host.py) against the FMI 2.0 headers FMPy ships, and run
 * under the LD_PRELOAD of libpython that `cosim doctor` reports: PythonFMU's binaries leave
 * Python's C API unresolved.  It extracts nothing and reads no XML: the test passes each FMU's
 * binary, GUID and resources URI, the value references of the connections, the parameters to
 * set and the columns to print.
 *
 * usage: host EXCHANGE DT N_STEPS STOP_TIME  PLANT_SO PLANT_GUID PLANT_URI  CONTROLLER_SO CONTROLLER_GUID
 *             CONTROLLER_URI  TOKEN...
 *   EXCHANGE   gauss-seidel (controller first) or jacobi
 *   TOKEN      link:SRC:VR:DST:VR   connect an output of SRC to an input of DST (p = plant, c = controller)
 *              real:INST:VR:VALUE   set a Real parameter before initialisation (VALUE as Python's repr)
 *              col:INST:VR          print this Real in every row
 * Prints one row per communication point t_k = k*DT, k = 0..N_STEPS: t and the columns, each "%.17g",
 * values read at t_k before anything steps there.  Exit code 0 when every call returned fmi2OK.
 */
#include <dlfcn.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_ITEMS 64

enum { PLANT, CONTROLLER, N_FMUS };
static const char *NAMES[N_FMUS] = {"plant", "controller"};

typedef struct {
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization;
    fmi2ExitInitializationModeTYPE *exit_initialization;
    fmi2TerminateTYPE *terminate;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2DoStepTYPE *do_step;
    void (*finalize_python)(void); /* PythonFMU's finalizePythonInterpreter */
} Fmu;

typedef struct {
    int inst;
    fmi2ValueReference vr;
} Ref;

static Fmu fmus[N_FMUS];
/* PythonFMU keeps a pointer to the callbacks for the instance's lifetime: static storage */
static fmi2CallbackFunctions callbacks;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    /* printed as text, not as a format: PythonFMU passes its message with no arguments */
    fprintf(stderr, "%s [%s] status %d: %s\n", name, category ? category : "", (int)status, message);
}

static void die(const char *what, const char *detail) {
    fprintf(stderr, "host: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(1);
}

static void check(fmi2Status status, int inst, const char *call, double t) {
    if (status != fmi2OK) {
        fprintf(stderr, "host: %s of %s at t = %.17g returned %d\n", call, NAMES[inst], t, (int)status);
        exit(1);
    }
}

static void *symbol(int inst, const char *name) {
    void *f = dlsym(fmus[inst].lib, name);
    if (!f) die("dlsym", dlerror());
    return f;
}

static int instance(const char *text) {
    if (strcmp(text, "p") == 0) return PLANT;
    if (strcmp(text, "c") == 0) return CONTROLLER;
    die("unknown instance (p or c)", text);
    return -1;
}

static unsigned long number(const char *text) {
    char *end;
    errno = 0;
    unsigned long value = strtoul(text, &end, 10);
    if (errno || *end || end == text) die("not a value reference", text);
    return value;
}

static double real(const char *text) {
    char *end;
    errno = 0;
    double value = strtod(text, &end); /* correctly rounded: Python's repr reads back to the same double */
    if (errno || *end || end == text) die("not a number", text);
    return value;
}

static void load(int inst, const char *binary, const char *guid, const char *uri) {
    Fmu *f = &fmus[inst];
    f->lib = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) die("dlopen", dlerror());
    f->instantiate = (fmi2InstantiateTYPE *)symbol(inst, "fmi2Instantiate");
    f->free_instance = (fmi2FreeInstanceTYPE *)symbol(inst, "fmi2FreeInstance");
    f->setup_experiment = (fmi2SetupExperimentTYPE *)symbol(inst, "fmi2SetupExperiment");
    f->enter_initialization = (fmi2EnterInitializationModeTYPE *)symbol(inst, "fmi2EnterInitializationMode");
    f->exit_initialization = (fmi2ExitInitializationModeTYPE *)symbol(inst, "fmi2ExitInitializationMode");
    f->terminate = (fmi2TerminateTYPE *)symbol(inst, "fmi2Terminate");
    f->get_real = (fmi2GetRealTYPE *)symbol(inst, "fmi2GetReal");
    f->set_real = (fmi2SetRealTYPE *)symbol(inst, "fmi2SetReal");
    f->do_step = (fmi2DoStepTYPE *)symbol(inst, "fmi2DoStep");
    f->finalize_python = (void (*)(void))dlsym(f->lib, "finalizePythonInterpreter"); /* PythonFMU only */
    f->c = f->instantiate(NAMES[inst], fmi2CoSimulation, guid, uri, &callbacks, fmi2False, fmi2True);
    if (!f->c) die("fmi2Instantiate returned NULL for", NAMES[inst]);
}

/* Copy the outputs of the links into `values` (read from their sources now). */
static void read_links(int n, const Ref *src, fmi2Real *values, double t) {
    for (int i = 0; i < n; i++)
        check(fmus[src[i].inst].get_real(fmus[src[i].inst].c, &src[i].vr, 1, &values[i]), src[i].inst, "fmi2GetReal",
              t);
}

/* Give the inputs of instance `inst` their values from `values` (the links ending there). */
static void write_links(int inst, int n, const Ref *dst, const fmi2Real *values, double t) {
    for (int i = 0; i < n; i++)
        if (dst[i].inst == inst) check(fmus[inst].set_real(fmus[inst].c, &dst[i].vr, 1, &values[i]), inst, "fmi2SetReal", t);
}

/* Read and write the links that end at `inst` only (Gauss-Seidel: just before it steps). */
static void feed(int inst, int n, const Ref *src, const Ref *dst, fmi2Real *values, double t) {
    for (int i = 0; i < n; i++) {
        if (dst[i].inst != inst) continue;
        check(fmus[src[i].inst].get_real(fmus[src[i].inst].c, &src[i].vr, 1, &values[i]), src[i].inst, "fmi2GetReal",
              t);
        check(fmus[inst].set_real(fmus[inst].c, &dst[i].vr, 1, &values[i]), inst, "fmi2SetReal", t);
    }
}

static void print_row(double t, int n, const Ref *cols) {
    printf("%.17g", t);
    for (int i = 0; i < n; i++) {
        fmi2Real v;
        check(fmus[cols[i].inst].get_real(fmus[cols[i].inst].c, &cols[i].vr, 1, &v), cols[i].inst, "fmi2GetReal", t);
        printf(" %.17g", v);
    }
    putchar('\n');
}

int main(int argc, char **argv) {
    if (argc < 11) die("usage: host EXCHANGE DT N_STEPS STOP_TIME PLANT_SO GUID URI CONTROLLER_SO GUID URI TOKEN...", NULL);
    int jacobi = strcmp(argv[1], "jacobi") == 0;
    if (!jacobi && strcmp(argv[1], "gauss-seidel") != 0) die("EXCHANGE is gauss-seidel or jacobi, not", argv[1]);
    double dt = real(argv[2]);
    long n_steps = (long)number(argv[3]);
    double stop_time = real(argv[4]);

    Ref src[MAX_ITEMS], dst[MAX_ITEMS], cols[MAX_ITEMS], par[MAX_ITEMS];
    double par_value[MAX_ITEMS];
    int n_links = 0, n_cols = 0, n_par = 0;
    for (int a = 11; a < argc; a++) {
        char token[256];
        if (strlen(argv[a]) >= sizeof token) die("token too long", argv[a]);
        strcpy(token, argv[a]);
        char *kind = strtok(token, ":");
        char *f1 = strtok(NULL, ":"), *f2 = strtok(NULL, ":"), *f3 = strtok(NULL, ":"), *f4 = strtok(NULL, ":");
        if (!kind || !f1 || !f2) die("bad token", argv[a]);
        if (strcmp(kind, "link") == 0 && f3 && f4 && n_links < MAX_ITEMS) {
            src[n_links] = (Ref){instance(f1), (fmi2ValueReference)number(f2)};
            dst[n_links++] = (Ref){instance(f3), (fmi2ValueReference)number(f4)};
        } else if (strcmp(kind, "real") == 0 && f3 && !f4 && n_par < MAX_ITEMS) {
            par[n_par] = (Ref){instance(f1), (fmi2ValueReference)number(f2)};
            par_value[n_par++] = real(f3);
        } else if (strcmp(kind, "col") == 0 && !f3 && n_cols < MAX_ITEMS) {
            cols[n_cols++] = (Ref){instance(f1), (fmi2ValueReference)number(f2)};
        } else {
            die("bad token", argv[a]);
        }
    }

    callbacks = (fmi2CallbackFunctions){logger, calloc, free, NULL, NULL};
    load(PLANT, argv[5], argv[6], argv[7]);
    load(CONTROLLER, argv[8], argv[9], argv[10]);
    for (int i = 0; i < N_FMUS; i++) {
        Fmu *f = &fmus[i];
        check(f->setup_experiment(f->c, fmi2False, 0.0, 0.0, fmi2True, stop_time), i, "fmi2SetupExperiment", 0.0);
        for (int p = 0; p < n_par; p++)
            if (par[p].inst == i) check(f->set_real(f->c, &par[p].vr, 1, &par_value[p]), i, "fmi2SetReal", 0.0);
        check(f->enter_initialization(f->c), i, "fmi2EnterInitializationMode", 0.0);
        check(f->exit_initialization(f->c), i, "fmi2ExitInitializationMode", 0.0);
    }

    fmi2Real values[MAX_ITEMS];
    for (long k = 0; k < n_steps; k++) {
        double t = k * dt;
        print_row(t, n_cols, cols);
        if (jacobi) { /* both read the other's outputs at t, then both step */
            read_links(n_links, src, values, t);
            write_links(CONTROLLER, n_links, dst, values, t);
            write_links(PLANT, n_links, dst, values, t);
            check(fmus[CONTROLLER].do_step(fmus[CONTROLLER].c, t, dt, fmi2True), CONTROLLER, "fmi2DoStep", t);
            check(fmus[PLANT].do_step(fmus[PLANT].c, t, dt, fmi2True), PLANT, "fmi2DoStep", t);
        } else { /* Gauss-Seidel, controller first: its torque from the samples at t acts over [t, t + dt) */
            feed(CONTROLLER, n_links, src, dst, values, t);
            check(fmus[CONTROLLER].do_step(fmus[CONTROLLER].c, t, dt, fmi2True), CONTROLLER, "fmi2DoStep", t);
            feed(PLANT, n_links, src, dst, values, t);
            check(fmus[PLANT].do_step(fmus[PLANT].c, t, dt, fmi2True), PLANT, "fmi2DoStep", t);
        }
    }
    print_row(n_steps * dt, n_cols, cols);

    for (int i = 0; i < N_FMUS; i++) {
        check(fmus[i].terminate(fmus[i].c), i, "fmi2Terminate", n_steps * dt);
        fmus[i].free_instance(fmus[i].c);
    }
    /* No instance of either library is alive now.  The plant's library started the interpreter
     * (it was instantiated first); the controller's found it running.  Release PythonFMU's state of
     * each before unloading it (PythonFMU 0.7.0 frees it twice otherwise), the starter's last. */
    for (int i = N_FMUS - 1; i >= 0; i--) {
        if (fmus[i].finalize_python) fmus[i].finalize_python();
        if (dlclose(fmus[i].lib) != 0) die("dlclose", dlerror());
    }
    if (fflush(stdout) != 0) die("writing the rows", strerror(errno));
    return 0;
}
