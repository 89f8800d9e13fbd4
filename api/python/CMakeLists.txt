# nemo_cpp, the Python module (a binding of the public API, nets/nemo.hpp): a package folder
# build/python/nemo_cpp/ (__init__.py + the _core extension), importable with
# PYTHONPATH=build/python; `cmake --install build --component python` puts it where
# Debian's python3 looks (NEMO_PYTHON_INSTALL_DIR, README "Python").
# The extension's sources, by concern (module.cpp says which is which).
pybind11_add_module(nemo_cpp_core MODULE module.cpp errors.cpp log.cpp arrays.cpp values.cpp nemos.cpp
                    model.cpp geometry.cpp files.cpp)
target_link_libraries(nemo_cpp_core PRIVATE nemo)
# nemo encode and nemo bop's pieces run in process (cli_jobs.cpp, for nemo_cpp.distributed).
if(TARGET nemo_cli_commands)
  target_sources(nemo_cpp_core PRIVATE cli_jobs.cpp)
  target_link_libraries(nemo_cpp_core PRIVATE nemo_cli_commands)
  target_compile_definitions(nemo_cpp_core PRIVATE NEMO_PYTHON_CLI_JOBS=1)
endif()
set(NEMO_PYTHON_PACKAGE_DIR ${CMAKE_BINARY_DIR}/python/nemo_cpp)
set_target_properties(nemo_cpp_core PROPERTIES OUTPUT_NAME _core
                      LIBRARY_OUTPUT_DIRECTORY ${NEMO_PYTHON_PACKAGE_DIR})
# __init__.py; model.py, utils.py, visualization.py: nemolib's modules' names (torch
# tensors through _torch.py); NeMO.pt files (_nemo_pt.py); official checkpoints (_checkpoint.py);
# distributed.py: the Dask helpers.
set(NEMO_PYTHON_SOURCES nemo_cpp/__init__.py nemo_cpp/model.py nemo_cpp/utils.py
    nemo_cpp/visualization.py nemo_cpp/_torch.py nemo_cpp/_nemo_pt.py nemo_cpp/_checkpoint.py
    nemo_cpp/distributed.py)
foreach(f ${NEMO_PYTHON_SOURCES})
  configure_file(${f} ${CMAKE_BINARY_DIR}/python/${f} COPYONLY)
endforeach()
# The converter, its safe unpickler and safetensors writer, and the atomic file writer, as
# _<name>.py: NeMO.pt files, and Model.from_checkpoint of an official checkpoint (nemo_cpp.model).
set(NEMO_WEIGHTS_PY safe_pickle safetensors_io convert_checkpoint atomic_write)
foreach(f ${NEMO_WEIGHTS_PY})
  configure_file(${PROJECT_SOURCE_DIR}/weights/${f}.py ${NEMO_PYTHON_PACKAGE_DIR}/_${f}.py COPYONLY)
endforeach()

execute_process(COMMAND ${PYTHON_EXECUTABLE} -c "import sysconfig; print(sysconfig.get_path('platlib'))"
                OUTPUT_VARIABLE NEMO_PYTHON_PLATLIB OUTPUT_STRIP_TRAILING_WHITESPACE)
set(NEMO_PYTHON_INSTALL_DIR ${NEMO_PYTHON_PLATLIB} CACHE PATH
    "Where `cmake --install --component python` puts the nemo_cpp package")
install(TARGETS nemo_cpp_core LIBRARY DESTINATION ${NEMO_PYTHON_INSTALL_DIR}/nemo_cpp
        COMPONENT python EXCLUDE_FROM_ALL)
install(FILES ${NEMO_PYTHON_SOURCES} DESTINATION ${NEMO_PYTHON_INSTALL_DIR}/nemo_cpp
        COMPONENT python EXCLUDE_FROM_ALL)
foreach(f ${NEMO_WEIGHTS_PY})
  install(FILES ${PROJECT_SOURCE_DIR}/weights/${f}.py DESTINATION ${NEMO_PYTHON_INSTALL_DIR}/nemo_cpp
          RENAME _${f}.py COMPONENT python EXCLUDE_FROM_ALL)
endforeach()
