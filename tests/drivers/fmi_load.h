/* Loading an FMU binary and its functions by name (dlopen / LoadLibrary), for the test
 * drivers fmi_run.c and fmi_fuzz.c. Only the standard FMI API is used: the drivers work with
 * any FMU binary, whatever C it was generated from. */
#ifndef LPVFMU_FMI_LOAD_H
#define LPVFMU_FMI_LOAD_H

#include <stdio.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#ifdef _WIN32
#include <windows.h>
typedef HMODULE fmu_library;
static fmu_library fmu_open(const char *path) { return LoadLibraryA(path); }
static void *fmu_symbol(fmu_library lib, const char *name) {
    FARPROC proc = GetProcAddress(lib, name);
    void *p;
    memcpy(&p, &proc, sizeof p);     /* object <-> function pointer without a cast warning */
    return p;
}
static void fmu_close(fmu_library lib) { FreeLibrary(lib); }
#else
#include <dlfcn.h>
typedef void *fmu_library;
static fmu_library fmu_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *fmu_symbol(fmu_library lib, const char *name) { return dlsym(lib, name); }
static void fmu_close(fmu_library lib) { dlclose(lib); }
#endif

/* LOAD(lib, fmi2DoStep) sets the variable fmi2DoStep (a pointer of fmi2DoStepTYPE) or NULL */
#define FMU_LOAD(lib, var) do {                                                   \
        void *sym_ = fmu_symbol((lib), #var);                                      \
        memcpy(&(var), &sym_, sizeof(var));                                        \
    } while (0)

#endif
